"""SigMF captures as the interference tape, and runs exported as SigMF.

Every capture here is synthesised in the test (band-limited noise per channel at known
levels, on/off bursts, a CW tone, a timing marker) and written as SigMF with the ``sigmf``
package, as an SDR tool would.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sigmf
import sigmf.validate
from sigmf import SigMFCollection
from sigmf_captures import (
    FRAMES,
    FS,
    LEVELS_DB,
    band_centre,
    band_noise,
    capture_samples,
    ci16,
    origin_of,
    small_scenario,
    write_sigmf,
)

from crn_hil.errors import CaptureError, CrnHilError
from crn_hil.io.log.frame_writer import FrameLogger
from crn_hil.io.log.reader import open_run_log
from crn_hil.io.log.run_info import make_run_info
from crn_hil.io.log.writer import RunLogWriter
from crn_hil.io.sigmf_files.capture_file import open_capture, open_captures
from crn_hil.io.sigmf_files.export import export_recording, read_frames
from crn_hil.policies import resolve_params
from crn_hil.rf.capture import CapturedInterference, CaptureStream
from crn_hil.rf.geometry import make_geometry
from crn_hil.rf.interference import true_echo_power
from crn_hil.rf.radar_equation import reference_gain
from crn_hil.run.engine import run_trial
from crn_hil.scenario_files import load_scenario


@pytest.fixture(scope="module")
def scenario():
    return small_scenario()


@pytest.fixture(scope="module")
def wideband(scenario):
    """Samples of a wideband capture: steady band-limited noise at LEVELS_DB, channel 1
    bursting +15 dB in frames 8..15."""
    n = capture_samples(scenario, FRAMES)
    t_s = (np.arange(n) - origin_of(FS, scenario)) / FS
    frame = np.floor(t_s / scenario.frame_s)
    burst = np.where((frame >= 8) & (frame < 16), 10 ** (15 / 20), 1.0)
    return band_noise(scenario, FS, band_centre(scenario), n, LEVELS_DB, 1, {1: burst})


@pytest.fixture(scope="module")
def wideband_file(tmp_path_factory, wideband, scenario):
    return write_sigmf(tmp_path_factory.mktemp("cap") / "wide", wideband, FS, band_centre(scenario))


def tape_levels_db(source, frames) -> np.ndarray:
    """(frames, N) tape levels in dB."""
    return 10 * np.log10(np.array([source.frame(k).level_w for k in range(frames)]))


def test_levels_timing_and_mapping_from_a_sigmf_file(wideband_file, scenario):
    cap = open_capture(wideband_file)
    assert cap.info["datatype"] == "ci16_le" and cap.info["hw"] == "synthesised SDR"
    assert cap.info["sha512_checked"] and len(cap.info["sha512"]) == 128
    assert cap.info["datetime"] == "2024-05-01T12:00:00Z"
    src = CapturedInterference(scenario, [cap.stream], full_scale_dbw=0.0)
    levels = tape_levels_db(src, FRAMES)
    steady = np.r_[0:8, 16:FRAMES]
    mean_db = 10 * np.log10(np.mean(10 ** (levels[steady] / 10), axis=0))
    assert np.all(np.abs(mean_db - LEVELS_DB) < 0.5), mean_db - LEVELS_DB
    rel = (mean_db - mean_db[0]) - (LEVELS_DB - LEVELS_DB[0])
    assert np.all(np.abs(rel) < 0.2), rel  # channel mapping: each its own level
    # the burst is in channel 1 exactly in frames 8..15, and nowhere else
    rise = levels[:, 1] - LEVELS_DB[1]
    assert np.all(rise[8:16] > 13) and np.all(np.abs(rise[steady]) < 1.0)
    others = np.delete(levels, 1, axis=1) - np.delete(LEVELS_DB, 1)
    assert np.all(np.abs(others) < 1.0)


def test_datatypes_give_the_same_levels(tmp_path, wideband, scenario):
    short = wideband[: capture_samples(scenario, 4)]
    got = {}
    for dt in ["ci16_be", "ci32_le", "ci8", "cu8", "cu16_le", "cf32_le", "cf64_be"]:
        cap = open_capture(write_sigmf(tmp_path / dt, short, FS, band_centre(scenario), dt))
        src = CapturedInterference(small_scenario(4), [cap.stream], full_scale_dbw=0.0)
        got[dt] = tape_levels_db(src, 4)
    ref = got.pop("cf64_be")
    for dt, lev in got.items():
        assert np.all(np.abs(lev - ref) < 0.1), (dt, lev - ref)


def _tone_source(s, tone_hz: float, amplitude: float) -> CapturedInterference:
    n = capture_samples(s, 3)
    fc = band_centre(s)
    z = amplitude * np.exp(2j * np.pi * (tone_hz - fc) / FS * np.arange(n))
    return CapturedInterference(s, [CaptureStream(ci16(z), FS, fc)], full_scale_dbw=0.0)


def test_cw_tone_keeps_frequency_phase_and_stays_in_its_channel():
    s = small_scenario(3)
    tape = _tone_source(s, s.centre_hz(3) + 2.5e6, 0.3).frame(1)
    x = tape.cubes[3, 0]  # (P, G)
    lag1 = np.vdot(x[:, :-1], x[:, 1:])
    assert abs(np.angle(lag1) / (2 * np.pi) * s.sample_rate_hz - 2.5e6) < 2e4
    # from pulse to pulse the phase advances by the tone's offset times the PRI
    step = np.angle(np.vdot(x[:-1], x[1:]))
    want = np.angle(np.exp(2j * np.pi * 2.5e6 * s.radar.pri_s))
    assert abs(np.angle(np.exp(1j * (step - want)))) < 0.02
    level_db = 10 * np.log10(tape.level_w)
    assert abs(level_db[3] - 20 * np.log10(0.3)) < 0.5
    assert np.all(np.delete(level_db, 3) < 20 * np.log10(0.3) - 70)


def test_a_tone_just_past_a_channel_edge_is_rejected():
    s = small_scenario(3)
    edge_hz = s.centre_hz(3) + s.channels.bandwidth_hz / 2
    level_db = 10 * np.log10(_tone_source(s, edge_hz + 0.5e6, 0.3).frame(1).level_w)
    assert level_db[3] < 20 * np.log10(0.3) - 65  # 0.5 MHz into the neighbour's band
    assert level_db[4] > 20 * np.log10(0.3) - 10  # where it belongs (near its edge)


def test_a_marker_lands_on_its_frame_pulse_and_gate_sample(scenario):
    s = small_scenario(8)
    n = capture_samples(s, 8)
    fc = band_centre(s)
    origin = origin_of(FS, s)
    k, p, g = 5, 3, 20
    t_s = k * s.frame_s + ((s.radar.frame_pulses - s.radar.dwell_pulses) / 2 + p) * s.radar.pri_s
    at = origin + round((t_s + g / s.sample_rate_hz) * FS)
    # a 20 MHz-wide sinc pulse centred on channel 2: one sample wide at the channel rate
    i = np.arange(n) - at
    z = (
        0.2
        * np.sinc(i * 0.9 * s.sample_rate_hz / FS)
        * np.exp(2j * np.pi * (s.centre_hz(2) - fc) / FS * i)
    )
    z += band_noise(s, FS, fc, n, np.full(5, -70.0), 3)
    src = CapturedInterference(s, [CaptureStream(ci16(z), FS, fc)], full_scale_dbw=0.0)
    assert src.origins == {0: origin}
    mags = np.abs(src.frame(k).cubes[2, 0])
    assert np.unravel_index(np.argmax(mags), mags.shape) == (p, g)
    for other in (k - 1, k + 1):
        assert np.abs(src.frame(other).cubes[2]).max() < 0.05 * mags.max()
    # starting the run one frame into the capture, gates 5 samples later: one frame
    # earlier, 5 samples earlier in the gate
    later = CapturedInterference(
        s.with_frames(7),
        [CaptureStream(ci16(z), FS, fc)],
        full_scale_dbw=0.0,
        start_s=s.frame_s,
        gate_offset=5,
    )
    mags = np.abs(later.frame(k - 1).cubes[2, 0])
    assert np.unravel_index(np.argmax(mags), mags.shape) == (p, g - 5)


def test_two_antennas_become_the_two_subarrays(scenario):
    s = small_scenario(2)
    n = capture_samples(s, 2)
    fc = band_centre(s)
    a0 = band_noise(s, FS, fc, n, LEVELS_DB, 4)
    a1 = band_noise(s, FS, fc, n, LEVELS_DB + 6.0, 5)
    comps = np.concatenate([ci16(a0), ci16(a1)], axis=1)
    tape = CapturedInterference(s, [CaptureStream(comps, FS, fc)], full_scale_dbw=0.0).frame(1)
    p = np.mean(np.abs(tape.cubes) ** 2, axis=(2, 3))  # (N, subarray)
    assert np.all(np.abs(10 * np.log10(p[:, 1] / p[:, 0]) - 6.0) < 1.0)


def test_one_capture_per_channel_at_a_rational_rate(tmp_path, scenario):
    """Five 30 MS/s captures (rate ratio 2/3: the polyphase path), one per channel, read
    through a SigMF collection."""
    fs = 30e6
    metas = []
    for ch, lev in enumerate(LEVELS_DB):
        fc = scenario.centre_hz(ch) + 1e6
        n = capture_samples(scenario, 4, fs)
        one = np.full(5, -200.0)
        one[ch] = lev
        z = band_noise(scenario, fs, fc, n, one, 10 + ch)
        metas.append(write_sigmf(tmp_path / f"ch{ch}", z, fs, fc).name)
    SigMFCollection(metafiles=metas, base_path=tmp_path).tofile(tmp_path / "per-channel")
    caps = open_captures(tmp_path / "per-channel.sigmf-collection")
    src = CapturedInterference(small_scenario(4), [c.stream for c in caps], full_scale_dbw=0.0)
    assert src.plan == [0, 1, 2, 3, 4]
    lev = 10 * np.log10(np.mean([src.frame(k).level_w for k in range(4)], axis=0))
    assert np.all(np.abs(lev - LEVELS_DB) < 0.5), lev - LEVELS_DB


def test_oracle_on_a_capture_prefers_its_quietest_channels(wideband, scenario):
    s = small_scenario(FRAMES)
    geometry = make_geometry(s, 7)
    stream = CaptureStream(ci16(wideband), FS, band_centre(s))
    src = CapturedInterference(s, [stream], geometry=geometry)
    assert src.reference == "median-sinr"
    result = run_trial(s, "oracle", 7, source=src, geometry=geometry)
    quietest = set(np.argsort(LEVELS_DB)[: s.network.nodes].tolist())  # {2, 0, 4}
    chosen = [set(c) for c in result.per_frame["channels"]]
    assert all(c == quietest for c in chosen), chosen
    sinr = np.array(result.per_frame["sinr_true_db"])
    assert sinr.shape == (FRAMES, s.network.nodes)


@pytest.mark.parametrize("reference", ["detector", "per-sample"])
def test_capture_is_calibrated_where_the_scenario_reads_its_median_sinr(wideband, reference):
    """Like the synthesised tape: the median true SINR over nodes x channels x frames, read
    at the detector (times the processing gain) or per sample, is the scenario's."""
    s = small_scenario(FRAMES, sinr_reference=reference)
    geometry = make_geometry(s, 7)
    stream = CaptureStream(ci16(wideband), FS, band_centre(s))
    src = CapturedInterference(s, [stream], geometry=geometry)
    levels = np.array([src.frame(k).level_w for k in range(FRAMES)])  # (K, N)
    echo = true_echo_power(s, geometry, FRAMES) * reference_gain(s)  # (K, M, N)
    sinr = echo / (levels[:, None, :] * src.node_gain[None] + s.noise_power_w)
    assert abs(10 * np.log10(np.median(sinr)) - s.interference.median_sinr_db) < 0.01


def test_capture_tape_is_deterministic_and_loops(wideband, scenario):
    stream = CaptureStream(
        ci16(wideband[: capture_samples(scenario, 6)]), FS, band_centre(scenario)
    )
    s = small_scenario(10)
    geometry = make_geometry(s, 3)
    with pytest.raises(
        CaptureError, match=r"holds 6 frames .* the run has 10.*--interference-loop"
    ):
        CapturedInterference(s, [stream], geometry=geometry)
    a = CapturedInterference(s, [stream], geometry=geometry, loop=True)
    b = CapturedInterference(s, [stream], geometry=geometry, loop=True)
    assert a.capture_frames == 6 and a.offset_db == b.offset_db
    for k in (0, 3, 9):
        fa, fb = a.frame(k), b.frame(k)
        assert fa.frame == k and fa.iq.tobytes() == fb.iq.tobytes()
        assert fa.scale.tobytes() == fb.scale.tobytes()
    again = a.frame(3)  # served from the calibration pass the first time, recomputed now
    assert again.iq.tobytes() == b.frame(3).iq.tobytes()
    looped = a.frame(8)
    assert looped.iq.tobytes() == a.frame(2).iq.tobytes() and looped.frame == 8


# --- bad input ---------------------------------------------------------------------------


def _error(fn, *args, **kw) -> str:
    with pytest.raises(CaptureError) as exc:
        fn(*args, **kw)
    msg = str(exc.value)
    assert isinstance(exc.value, CrnHilError) and "\n" not in msg
    return msg


def test_a_capture_that_misses_channels_is_refused(tmp_path, scenario):
    z = band_noise(scenario, 60e6, scenario.centre_hz(1), 200_000, LEVELS_DB, 1)
    cap = open_capture(write_sigmf(tmp_path / "narrow", z, 60e6, scenario.centre_hz(1)))
    msg = _error(CapturedInterference, scenario, [cap.stream], full_scale_dbw=0.0)
    assert "does not cover channel 3" in msg and "channel" in msg and "4 (" in msg


@pytest.fixture()
def small_file(tmp_path, wideband, scenario):
    return write_sigmf(tmp_path / "small", wideband[:50_000], FS, band_centre(scenario))


def _rewrite_meta(meta: Path, edit) -> None:
    doc = json.loads(meta.read_text())
    edit(doc)
    meta.write_text(json.dumps(doc))


def test_unsupported_and_mismatched_datatypes_are_refused(small_file):
    _rewrite_meta(small_file, lambda d: d["global"].update({"core:datatype": "rf32_le"}))
    assert "real-valued" in _error(open_capture, small_file)
    _rewrite_meta(small_file, lambda d: d["global"].update({"core:datatype": "ci16"}))
    assert "no byte order" in _error(open_capture, small_file)
    _rewrite_meta(
        small_file,
        lambda d: d["global"].update({"core:datatype": "cf32_le", "core:num_channels": 3}),
    )
    assert "does not match the data" in _error(open_capture, small_file)


def test_a_missing_or_cut_dataset_is_refused(small_file):
    data = small_file.with_suffix(".sigmf-data")
    body = data.read_bytes()
    data.write_bytes(body[: len(body) // 2])
    assert "shorter than its metadata says" in _error(open_capture, small_file)
    data.write_bytes(b"")
    assert "holds no samples" in _error(open_capture, small_file)
    data.unlink()
    assert "is missing" in _error(open_capture, small_file)


def test_a_sha512_mismatch_is_refused(small_file):
    data = small_file.with_suffix(".sigmf-data")
    body = bytearray(data.read_bytes())
    body[1000] ^= 0x01
    data.write_bytes(bytes(body))
    assert "does not match the core:sha512" in _error(open_capture, small_file)
    assert open_capture(small_file, check_sha512=False).info["sha512_checked"] is False


def test_non_sigmf_files_are_refused(tmp_path, small_file):
    other = tmp_path / "other.sigmf-meta"
    other.write_text(json.dumps({"hello": "world"}))
    assert "not SigMF metadata" in _error(open_capture, other)
    _rewrite_meta(small_file, lambda d: d["global"].pop("core:datatype"))
    assert "not valid SigMF metadata" in _error(open_capture, small_file)
    other.write_text("name = 'a toml file'")
    assert "is not JSON" in _error(open_capture, other)
    assert "does not exist" in _error(open_capture, tmp_path / "nothing.sigmf-meta")


def test_a_capture_shorter_than_a_frame_or_without_ordering_is_refused(wideband, scenario):
    stream = CaptureStream(ci16(wideband[:20_000]), FS, band_centre(scenario))
    assert "holds no whole frame" in _error(
        CapturedInterference, scenario, [stream], full_scale_dbw=0.0
    )
    s = small_scenario(ordering=False)
    assert "ordering = false" in _error(CapturedInterference, s, [stream], full_scale_dbw=0.0)


# --- export ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    s = load_scenario("quick").with_frames(5)
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    with RunLogWriter(path) as w:
        w.start(make_run_info(s, 4, "random", resolve_params("random", None)))
        run_trial(s, "random", 4, observer=FrameLogger(w, s, make_geometry(s, 4)))
    return path


def test_export_validates_and_reads_back_bit_exact(recording, tmp_path):
    out = tmp_path / "export"
    result = export_recording(recording, out)
    assert result.frames == 5 and result.collection.is_file()
    metas = sorted(str(p) for p in out.glob("*.sigmf-meta"))
    assert len(metas) == 3 * 2 + 5
    sigmf.validate.main(tuple(metas))  # the sigmf validator; exits non-zero on any failure
    coll = sigmf.fromfile(str(result.collection))  # checks every stream's metadata hash
    assert sorted(coll.get_stream_names()) == sorted(result.datasets)
    log = open_run_log(recording)
    s = log.scenario
    wanted = ["/env/tape"] + [f"/node/{m}/{x}" for m in range(3) for x in ("iq", "estimate")]
    msgs = [m for _, _, m in log.decoded(wanted)]
    blocks = [m for m in msgs if type(m).__name__ == "IQBlock"]
    estimates = {(e.node, e.frame): e for e in msgs if type(e).__name__ == "NodeEstimate"}
    for m in range(3):
        cubes = read_frames(out / f"node-{m}-iq.sigmf-meta")
        snippets = read_frames(out / f"node-{m}-listen.sigmf-meta")
        meta = json.loads((out / f"node-{m}-iq.sigmf-meta").read_text())
        for b in (b for b in blocks if b.node == m):
            assert cubes[b.frame].tobytes() == b.cube.tobytes()
            assert snippets[b.frame].tobytes() == b.listen.tobytes()
            assert meta["captures"][b.frame]["core:frequency"] == s.centre_hz(b.channel)
            ann = meta["annotations"][b.frame]
            est = estimates[(m, b.frame)]
            assert ann["crn_hil:channel"] == b.channel and ann["crn_hil:detected"] == est.detected
            assert ann.get("crn_hil:sinr_db") == est.sinr_db
            assert ann["crn_hil:scale"] == b.cube_scale
    tapes = [m for m in msgs if type(m).__name__ == "TapeFrame"]
    for n in range(5):
        back = read_frames(out / f"tape-ch{n}.sigmf-meta")
        assert all(back[t.frame].tobytes() == t.iq[n].tobytes() for t in tapes)


def test_export_is_deterministic_and_never_overwrites(recording, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    export_recording(recording, a)
    export_recording(recording, b)
    files = sorted(p.name for p in a.iterdir())
    assert files == sorted(p.name for p in b.iterdir())
    assert all((a / f).read_bytes() == (b / f).read_bytes() for f in files)
    before = {f: (a / f).read_bytes() for f in files}
    assert "already exists" in _error(export_recording, recording, a)
    assert {f: (a / f).read_bytes() for f in files} == before
    export_recording(recording, a, force=True)
    assert not list(tmp_path.glob(".*.partial"))


_TAPE_HASH = """
import dataclasses, hashlib, numpy as np
from crn_hil.rf.capture import CaptureStream, CapturedInterference
from crn_hil.scenario_files import load_scenario
s = load_scenario("quick").with_frames(2)
s = dataclasses.replace(s, radar=dataclasses.replace(s.radar, frame_pulses=12, dwell_pulses=8))
fc = (s.centre_hz(0) + s.centre_hz(4)) / 2
x = np.random.Generator(np.random.PCG64(5)).standard_normal((3_000_000, 1, 2)) * 2000
src = CapturedInterference(s, [CaptureStream(x.astype("<i2"), 120e6, fc)], full_scale_dbw=0.0)
h = hashlib.sha256()
for k in range(2):
    h.update(src.frame(k).iq.tobytes())
print(h.hexdigest())
"""


def test_tape_bytes_do_not_depend_on_blas_threads():
    import os
    import subprocess
    import sys

    digests = set()
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        run = subprocess.run(
            [sys.executable, "-c", _TAPE_HASH], env=env, capture_output=True, text=True, check=True
        )
        digests.add(run.stdout.strip())
    assert len(digests) == 1, digests
