#!/usr/bin/env node
// Read a crn-hil recording the way Foxglove does (@mcap/core + @mcap/support), decode every
// message of every channel with its own schema, validate every foxglove.* message against
// @foxglove/schemas (tightened: every property required, no extras) and every JSON channel
// against the JSON Schema in its schema record, and check crn_hil.* payload shapes. The
// foxglove.layout metadata record (foxglove-sdk's layout JSON under the key "") must parse,
// and every message path its panels name must resolve on a decoded message of that topic;
// every foxglove.Log must carry its message's log time. --json also reports the layout's
// panels, the decoded events and the first and last log times.
//
//   node validate_mcap.mjs FILE.mcap [--allow-truncated] [--json]
//
// --json prints one JSON object (mode, per-topic counts, failures) instead of text.
// Exit 0 = every message decoded and valid; 1 = failures; 2 = unreadable / usage.
import { open, readFile } from "node:fs/promises";
import { createRequire } from "node:module";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import AjvModule from "ajv";

const require = createRequire(import.meta.url);
const foxgloveSchemas = require("@foxglove/schemas/jsonschema");
const Ajv = AjvModule.default ?? AjvModule;

const argv = process.argv.slice(2);
const file = argv.find((a) => !a.startsWith("--"));
const allowTruncated = argv.includes("--allow-truncated");
const asJson = argv.includes("--json");
if (!file) {
  console.error("usage: node validate_mcap.mjs FILE.mcap [--allow-truncated] [--json]");
  process.exit(2);
}

const ajv = new Ajv({ strict: false, allErrors: true });
ajv.removeKeyword("contentEncoding");
ajv.addKeyword({
  keyword: "contentEncoding",
  type: "string",
  schemaType: "string",
  validate: (enc, s) => enc !== "base64" || (s.length % 4 === 0 && /^[A-Za-z0-9+/]*={0,2}$/.test(s)),
});
const tighten = (n) => {
  if (Array.isArray(n)) return n.map(tighten);
  if (!n || typeof n !== "object") return n;
  const o = Object.fromEntries(Object.entries(n).map(([k, v]) => [k, tighten(v)]));
  if (o.type === "object" && o.properties) {
    o.required = Object.keys(o.properties);
    o.additionalProperties = false;
  }
  return o;
};
const foxglove = new Map();
for (const s of Object.values(foxgloveSchemas)) {
  if (s && typeof s.title === "string" && s.title.startsWith("foxglove.")) {
    foxglove.set(s.title, ajv.compile(tighten(s)));
  }
}

// protobufjs -> the shape of Foxglove's JSON schemas
const TO_OBJECT = { longs: String, enums: Number, bytes: String, defaults: true, arrays: true };
const TIME = new Set([".google.protobuf.Timestamp", ".google.protobuf.Duration"]);
const LONG = new Set(["int64", "uint64", "sint64", "fixed64", "sfixed64"]);
const num = (v) => {
  const n = Number(v);
  if (!Number.isSafeInteger(n)) throw new Error(`64-bit value ${v} is not a safe integer`);
  return n;
};
function normalize(type, obj) {
  const out = { ...obj };
  for (const f of type.fieldsArray) {
    const conv = (v) => {
      const rt = f.resolvedType;
      if (rt && rt.fieldsArray) {
        const val = v ?? rt.toObject(rt.create(), TO_OBJECT);
        return TIME.has(rt.fullName) ? { sec: num(val.seconds), nsec: val.nanos } : normalize(rt, val);
      }
      return LONG.has(f.type) && v != null ? num(v) : v;
    };
    const v = out[f.name];
    if (f.map) out[f.name] = Object.fromEntries(Object.entries(v ?? {}).map(([k, x]) => [k, conv(x)]));
    else if (f.repeated) out[f.name] = (v ?? []).map(conv);
    else if (v !== undefined || !f.partOf) out[f.name] = conv(v); // proto3 optional: absent stays absent
  }
  return out;
}

const b64len = (s) => (s.length / 4) * 3 - (s.endsWith("==") ? 2 : s.endsWith("=") ? 1 : 0);
const prod = (a) => a.reduce((x, y) => x * y, 1);
const BPP = { mono8: 1, "32FC1": 4, rgb8: 3, rgba8: 4, mono16: 2 };

// checks JSON Schema cannot express (shapes of the arrays inside crn_hil messages)
function semantic(name, m) {
  const e = [];
  const len = (field, want) => {
    if (m[field].length !== want) e.push(`${field}: ${m[field].length} values, shape says ${want}`);
  };
  const bytes = (field, want) => {
    if (b64len(m[field]) !== want) e.push(`${field}: ${b64len(m[field])} B, shape says ${want}`);
  };
  switch (name) {
    case "foxglove.RawImage": {
      const bpp = BPP[m.encoding];
      if (!bpp) e.push(`unexpected encoding ${m.encoding}`);
      else if (m.step < m.width * bpp) e.push("step < width * bpp");
      if (b64len(m.data) < m.step * m.height) e.push("data shorter than step * height");
      break;
    }
    case "crn_hil.IQBlock":
      bytes("cube", 2 * prod(m.cube_shape));
      bytes("listen", 2 * prod(m.listen_shape));
      if (m.cube_shape.length !== 4) e.push("cube_shape must have 4 dims");
      break;
    case "crn_hil.TapeFrame":
      bytes("iq", 2 * prod(m.iq_shape));
      len("scale", m.iq_shape[0]);
      len("level_w", m.iq_shape[0]);
      len("node_gain", prod(m.node_gain_shape));
      break;
    case "crn_hil.FrameTruth":
      len("sinr", prod(m.sinr_shape));
      break;
    case "crn_hil.TrackState":
      len("position_m", 2);
      len("covariance", 16);
      break;
    case "crn_hil.Feedback":
      if (m.values.length !== m.value_count) e.push("value_count != number of values");
      break;
    default:
  }
  return e;
}

function decoderFor(channel, schema) {
  if (!schema) throw new Error("channel has no schema");
  if (channel.messageEncoding === "protobuf") {
    if (schema.encoding !== "protobuf") throw new Error(`schema encoding ${schema.encoding}`);
    const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
    return (d) => normalize(type, type.toObject(type.decode(d), TO_OBJECT));
  }
  if (channel.messageEncoding === "json") {
    if (schema.encoding !== "jsonschema") throw new Error(`schema encoding ${schema.encoding}`);
    const td = new TextDecoder("utf-8", { fatal: true });
    const check = ajv.compile(JSON.parse(td.decode(schema.data)));
    return (d) => {
      const m = JSON.parse(td.decode(d));
      if (!check(m)) throw new Error(`jsonschema: ${ajv.errorsText(check.errors)}`);
      return m;
    };
  }
  throw new Error(`unsupported message encoding ${channel.messageEncoding}`);
}

async function* indexed(path, handlers, info) {
  const fh = await open(path, "r");
  try {
    const readable = {
      size: async () => BigInt((await fh.stat()).size),
      read: async (offset, size) => {
        const buf = new Uint8Array(Number(size));
        const { bytesRead } = await fh.read(buf, 0, buf.length, Number(offset));
        if (bytesRead !== buf.length) throw new Error(`short read at ${offset}`);
        return buf;
      },
    };
    const r = await McapIndexedReader.Initialize({ readable, decompressHandlers: handlers });
    info.mode = "indexed";
    info.statistics = r.statistics;
    for await (const md of r.readMetadata()) {
      info.metadata.push(md.name);
      info.records.set(md.name, md.metadata);
    }
    for await (const msg of r.readMessages({ validateCrcs: true })) {
      const ch = r.channelsById.get(msg.channelId);
      yield { msg, ch, schema: r.schemasById.get(ch.schemaId) };
    }
  } finally {
    await fh.close();
  }
}

async function* streamed(path, handlers, info) {
  info.mode = "stream";
  const r = new McapStreamReader({ decompressHandlers: handlers, validateCrcs: true });
  r.append(new Uint8Array(await readFile(path)));
  const schemas = new Map();
  const channels = new Map();
  for (;;) {
    let rec;
    try {
      rec = r.nextRecord();
    } catch (e) {
      info.streamError = String(e.message ?? e);
      break;
    }
    if (!rec) break;
    if (rec.type === "Schema") schemas.set(rec.id, rec);
    else if (rec.type === "Channel") channels.set(rec.id, rec);
    else if (rec.type === "Metadata") {
      info.metadata.push(rec.name);
      info.records.set(rec.name, rec.metadata);
    }
    else if (rec.type === "Message") {
      const ch = channels.get(rec.channelId);
      if (!ch) throw new Error(`message on unknown channel ${rec.channelId}`);
      yield { msg: rec, ch, schema: schemas.get(ch.schemaId) };
    }
  }
  info.truncated = !r.done();
}

// the layout record: foxglove-sdk's Layout JSON under the key ""; every topic and message
// path its panels name must exist in the file (resolved on the topic's first message)
const PATH_KEYS = new Set(["value", "topicToRender", "imageTopic", "topicPath"]);
function layoutPaths(node, out) {
  if (Array.isArray(node)) node.forEach((x) => layoutPaths(x, out));
  else if (node && typeof node === "object") {
    for (const [k, v] of Object.entries(node)) {
      if (PATH_KEYS.has(k) && typeof v === "string") out.push(v);
      else if (k === "topics" && v && typeof v === "object") out.push(...Object.keys(v));
      else layoutPaths(v, out);
    }
  }
  return out;
}
function panelTypes(node, out) {
  if (Array.isArray(node)) node.forEach((x) => panelTypes(x, out));
  else if (node && typeof node === "object") {
    if (node.type === "panel") out.push(node.panelType);
    for (const [k, v] of Object.entries(node)) if (k !== "config") panelTypes(v, out);
  }
  return out;
}
function resolve(path, firstOf) {
  const dot = path.indexOf(".");
  const topic = dot < 0 ? path : path.slice(0, dot);
  if (!firstOf.has(topic)) return `topic ${topic} is not in the file`;
  let v = firstOf.get(topic);
  for (const [, field, index] of (dot < 0 ? "" : path.slice(dot)).matchAll(/\.(\w+)|\[(\d+)\]/g)) {
    v = field !== undefined ? v?.[field] : v?.[Number(index)];
    if (v === undefined) return `${path} does not resolve on a ${topic} message`;
  }
  return null;
}
function checkLayout(record, firstOf, failures) {
  if (!record) return null;
  let layout;
  try {
    layout = JSON.parse(record.get(""));
  } catch (e) {
    failures.push(`foxglove.layout: the value of key "" is not JSON (${e.message})`);
    return null;
  }
  if (layout.version !== 1 || !layout.content) failures.push("foxglove.layout: no version 1 content");
  const paths = layoutPaths(layout.content, []);
  for (const p of paths) {
    const why = resolve(p, firstOf);
    if (why) failures.push(`foxglove.layout: ${why}`);
  }
  return { keys: [...record.keys()], version: layout.version, panels: panelTypes(layout.content, []), paths };
}

async function main() {
  const handlers = await loadDecompressHandlers();
  const failures = [];
  const topics = new Map();
  const decoders = new Map();
  let info = { metadata: [], records: new Map() };
  const firstOf = new Map(); // topic -> its first decoded message
  const events = [];
  let firstTime = null;
  let lastTime = -1n;
  const consume = async (it) => {
    for await (const { msg, ch, schema } of it) {
      let t = topics.get(ch.topic);
      if (!t) topics.set(ch.topic, (t = { schema: schema?.name ?? "", encoding: ch.messageEncoding, messages: 0, failed: 0, id: ch.id }));
      t.messages++;
      if (msg.logTime < lastTime) failures.push(`${ch.topic}: log time goes backwards`);
      lastTime = msg.logTime;
      firstTime ??= msg.logTime;
      const fail = (why) => {
        t.failed++;
        if (failures.length < 50) failures.push(`${ch.topic} @${msg.logTime}: ${why}`);
      };
      try {
        if (!decoders.has(ch.id)) decoders.set(ch.id, decoderFor(ch, schema));
        const m = decoders.get(ch.id)(msg.data);
        const name = schema.name;
        if (name.startsWith("foxglove.")) {
          const v = foxglove.get(name);
          if (!v) fail(`unknown Foxglove schema ${name}`);
          else if (!v(m)) fail(`${name}: ${ajv.errorsText(v.errors)}`);
        }
        for (const e of semantic(name, m)) fail(`${name}: ${e}`);
        if (!firstOf.has(ch.topic)) firstOf.set(ch.topic, m);
        if (name === "foxglove.Log") {
          const ns = BigInt(m.timestamp.sec) * 1000000000n + BigInt(m.timestamp.nsec);
          if (ns !== msg.logTime) fail(`foxglove.Log stamped ${ns}, logged at ${msg.logTime}`);
          events.push({ log_time: String(msg.logTime), level: m.level, name: m.name, message: m.message });
        }
      } catch (e) {
        fail(String(e.message ?? e));
      }
    }
  };
  try {
    await consume(indexed(file, handlers, info));
  } catch (e) {
    if (info.mode === "indexed") throw e;
    info = { metadata: [], records: new Map(), indexedError: String(e.message ?? e) };
    topics.clear();
    firstOf.clear();
    events.length = 0;
    firstTime = null;
    lastTime = -1n;
    await consume(streamed(file, handlers, info));
  }
  if (info.statistics) {
    for (const [id, n] of info.statistics.channelMessageCounts) {
      const got = [...topics.values()].find((t) => t.id === id)?.messages ?? 0;
      if (BigInt(got) !== n) failures.push(`channel ${id}: statistics say ${n}, read ${got}`);
    }
  }
  if (!info.metadata.includes("crn-hil.run")) failures.push("no crn-hil.run metadata record");
  if (info.mode === "stream" && info.truncated && !allowTruncated) {
    failures.push(`file is truncated (${info.streamError ?? "no footer"})`);
  }
  const layout = checkLayout(info.records.get("foxglove.layout"), firstOf, failures);
  const total = [...topics.values()].reduce((s, t) => s + t.messages, 0);
  if (asJson) {
    const out = {
      mode: info.mode,
      truncated: Boolean(info.truncated),
      total,
      topics: Object.fromEntries([...topics].map(([k, t]) => [k, { schema: t.schema, encoding: t.encoding, messages: t.messages, failed: t.failed }])),
      metadata: info.metadata,
      layout,
      events,
      first_log_time: firstTime === null ? null : String(firstTime),
      last_log_time: lastTime < 0n ? null : String(lastTime),
      failures,
    };
    console.log(JSON.stringify(out));
  } else {
    console.log(`${file}: mode=${info.mode}`);
    for (const [k, t] of [...topics].sort()) {
      console.log(`  ${k.padEnd(30)} ${String(t.messages).padStart(6)}  ${t.encoding.padEnd(8)} ${t.schema}${t.failed ? `  FAILED ${t.failed}` : ""}`);
    }
    console.log(`  total messages: ${total}`);
    for (const f of failures) console.log(`FAIL ${f}`);
    console.log(failures.length ? `INVALID (${failures.length} failures)` : "OK");
  }
  process.exitCode = failures.length ? 1 : 0; // not exit(): a pipe gets all of stdout first
}

main().catch((e) => {
  console.error(`error: ${e.stack ?? e}`);
  process.exit(2);
});
