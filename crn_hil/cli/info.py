"""``crn-hil info FILE.mcap``: what a recording holds and whether it is intact."""

from __future__ import annotations

import click

from crn_hil.errors import RecordingError
from crn_hil.text import printable


def _fmt_bytes(n: int) -> str:
    for unit, div in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= div:
            return f"{n / div:.1f} {unit}"
    return f"{n} B"


@click.command()
@click.argument("path", type=click.Path(dir_okay=False))
@click.option(
    "--recover",
    "recover_to",
    type=click.Path(dir_okay=False),
    default=None,
    metavar="OUT.mcap",
    help="Write every complete record of a (truncated) recording to a valid, indexed file.",
)
@click.option("--force", is_flag=True, help="Overwrite OUT.mcap if it exists (never the input).")
def info(path: str, recover_to: str | None, force: bool) -> None:
    """Show a recording's scenario, policy, seed, topics and integrity.

    Exit status: 0 if the file is complete (or --recover succeeded), 2 if it is truncated
    or damaged."""
    from crn_hil.files import check_outputs
    from crn_hil.io.log import topics
    from crn_hil.io.log.reader import open_run_log
    from crn_hil.io.log.recover import recover

    if recover_to:
        check_outputs({"--recover": recover_to}, [path], force=force)
    log = open_run_log(path, check_metadata=False)
    integ = log.scan()
    echo = _echo
    echo(f"file        {path} ({_fmt_bytes(integ.file_bytes)})")
    _run_lines(log)
    stats = log.topic_stats
    frames = stats[topics.STATE].messages if topics.STATE in stats else 0
    echo(f"frames      {frames} recorded")
    _time_lines(log, stats)
    echo(f"integrity   {integ.describe()}")
    _bus_lines(log)
    echo("topics:")
    width = max((len(printable(t)) for t in stats), default=10)
    echo(f"  {'topic'.ljust(width)}  {'schema':22} {'messages':>8} {'payload':>10}")
    for topic in sorted(stats):
        s = stats[topic]
        schema = topics.schema_of(topic) if _known(topic) else "?"
        name = printable(topic).ljust(width)
        echo(f"  {name}  {schema:22} {s.messages:8d} {_fmt_bytes(s.bytes):>10}")
    total = sum(s.bytes for s in stats.values())
    echo(f"  {'total'.ljust(width)}  {'':22} {integ.messages:8d} {_fmt_bytes(total):>10}")
    if recover_to:
        done = recover(path, recover_to, force=force)
        for line in done.lines():
            echo(line)
        fixed = open_run_log(recover_to, check_metadata=False).scan()
        echo(f"recovered   {fixed.messages} messages -> {recover_to} ({fixed.describe()})")
        return
    if log.info is None:
        raise RecordingError(f"{path} cannot be replayed: {log.info_error}")
    if integ.damaged_metadata:
        names = ", ".join(integ.damaged_metadata)
        raise RecordingError(
            f"{path} is damaged: its metadata record {names} does not match its digest, so "
            "replay refuses the file (re-record the run)"
        )
    if integ.damaged:
        raise RecordingError(
            f"{path} is damaged: {integ.messages} messages in {integ.chunks} intact chunks are "
            f"readable; run `crn-hil info {path} --recover OUT.mcap`"
        )
    if not integ.complete:
        raise RecordingError(
            f"{path} is truncated: {integ.messages} messages in {integ.chunks} complete chunks "
            f"are recoverable; run `crn-hil info {path} --recover OUT.mcap`"
        )


def _echo(text: str) -> None:
    click.echo(printable(text, keep_newlines=True))


def _run_lines(log) -> None:
    """The run metadata (or why it cannot be shown)."""
    ri = log.info
    if ri is None:
        _echo(f"run         UNREADABLE: {log.info_error}")
        return
    sc = ri.scenario
    net, ch, run = (_table(sc, k) for k in ("network", "channels", "run"))
    _echo(f"format      {ri.format}, written by crn-hil {ri.crn_hil_version} ({ri.mode})")
    _echo(f"run         {ri.run_id}")
    _echo(
        f"scenario    {sc.get('name', '?')}: {net.get('nodes', '?')} nodes, "
        f"{ch.get('count', '?')} channels, {run.get('frames', '?')} frames planned"
    )
    _echo(f"policy      {ri.policy} {ri.params}")
    _echo(f"seed        {ri.seed} (trial {ri.trial})")
    captured = ri.extra.get("interference") if isinstance(ri.extra, dict) else None
    if isinstance(captured, dict):
        from crn_hil.app.interference import interference_lines

        for line in interference_lines(captured):
            _echo(line)
    for name, why in log.damaged_metadata.items():
        _echo(f"metadata    {name} is DAMAGED: {why}; the values above cannot be trusted")


def _time_lines(log, stats) -> None:
    """The start time (the scenario's) and the first and last log times (Unix epoch)."""
    from crn_hil.timebase import utc_of_ns

    if log.info is not None:
        _echo(f"start time  {log.info.start_time_utc} (frame 0 starts; [run] start_time)")
    starts = [s.first_ns for s in stats.values() if s.first_ns is not None]
    ends = [s.last_ns for s in stats.values() if s.last_ns is not None]
    if starts:
        first, last = min(starts), max(ends)
        _echo(f"log times   {utc_of_ns(first)} .. {utc_of_ns(last)} (mid-frame)")
        _echo(f"            first {first} ns since the Unix epoch, last {last}")
    from crn_hil.io.log.layout import LAYOUT_METADATA_NAME, describe_layout

    if LAYOUT_METADATA_NAME in log.metadata:
        what = describe_layout(log.metadata[LAYOUT_METADATA_NAME])
        _echo(f"layout      {LAYOUT_METADATA_NAME} metadata record: {what}")


def _table(scenario: dict, key: str) -> dict:
    value = scenario.get(key)
    return value if isinstance(value, dict) else {}


def _bus_lines(log) -> None:
    from crn_hil.io.log.reader import parse_bus_report
    from crn_hil.io.log.run_info import BUS_METADATA_NAME

    bus = log.metadata.get(BUS_METADATA_NAME)  # distributed runs: written when the recorder ends
    if bus is None:
        return
    try:
        rep = parse_bus_report(bus)
    except RecordingError as exc:
        _echo(f"bus         UNREADABLE: {exc}")
        return
    missing = rep["missing"]
    lost = ", ".join(f"node {m}: {len(f)} frames from {f[0]}" for m, f in missing.items())
    _echo(f"bus         missing {lost or 'none'}; late frames {rep.get('late_frames', '?')}")
    for line in _link_lines(rep):
        _echo(f"            {line}")
    if rep.get("interrupted"):
        _echo(f"            interrupted: {rep['interrupted']}")


SHOWN = 8  # per-frame values shown on a line (all of them are in the metadata)


def _link_lines(rep: dict) -> list[str]:
    """The dropped nodes, the frames held up by a node, the missed deadlines (by how much)."""
    from crn_hil.io.log.run_info import DROP_REASONS

    why = DROP_REASONS.get
    out = [
        f"dropped: node {m} at frame {d['frame']} ({why(d['reason'], d['reason'])})"
        for m, d in rep["dropped"].items()
    ]
    held = rep["held_up"]
    if held:
        each = [f"{k}: {h['s']:.2f} s (node {h['node']})" for k, h in held.items()]
        out.append(f"held up: {_frames(len(held))}: " + _some(each))
    late = {int(k): v for k, v in rep["deadline_misses_ms"].items()}
    if late:
        worst = max(late, key=late.__getitem__)
        each = [f"{k}: {v:.1f}" for k, v in late.items()]
        out.append(
            f"missed deadlines: {_frames(len(late))} ({_ranges(sorted(late))}), worst "
            f"{late[worst]:.1f} ms (frame {worst}); ms by frame: " + _some(each)
        )
    return out


def _frames(n: int) -> str:
    return f"{n} frame{'' if n == 1 else 's'}"


def _some(items: list[str]) -> str:
    return ", ".join(items[:SHOWN]) + (", ..." if len(items) > SHOWN else "")


def _ranges(frames: list[int]) -> str:
    """``[3, 4, 5, 9]`` as ``3-5, 9``."""
    runs: list[list[int]] = []
    for k in frames:
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    return ", ".join(f"{a}-{b}" if b > a else f"{a}" for a, b in runs)


def _known(topic: str) -> bool:
    from crn_hil.io.log import topics

    try:
        topics.spec_of(topic)
    except Exception:
        return False
    return True
