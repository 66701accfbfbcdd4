"""Node processing against truth: estimates come from the IQ, so they can be checked."""

import math

import numpy as np
import pytest

from crn_hil.dsp.node_processing import NodeProcessor
from crn_hil.messages import IQBlock
from crn_hil.rf import antenna
from crn_hil.rf.emulator import Emulator
from crn_hil.rf.footprint import Footprint
from crn_hil.rf.geometry import make_geometry
from crn_hil.rf.interference import SynthesizedInterference
from crn_hil.rf.iq import quantize
from crn_hil.rf.radar_equation import (
    processing_gain,
    range_crb_m,
    sin_angle_crb,
    velocity_crb_mps,
)
from crn_hil.rf.waveform import delayed_pulses
from crn_hil.run.engine import run_trial
from crn_hil.scenario import scenario_from_dict
from crn_hil.scenario_files import load_scenario


class _Collect:
    """Per node-frame: truth (received post SINR, errors against the true geometry and the
    beam's pointing) and what the node reported."""

    def __init__(self, scenario, seed):
        self.s, self.geo, self.rows = scenario, make_geometry(scenario, seed), []

    def on_frame(self, rec):
        t = rec.emulated.truth
        for e in rec.estimates:
            if t.collided[e.node]:
                continue
            d = t.target_m - self.geo.nodes_m[e.node]
            r = float(np.hypot(*d))
            vr = float(d @ t.target_velocity_mps) / r
            u = math.sin(math.atan2(d[1], d[0]) - e.pointing_rad)
            g = float(t.chosen_sinr[e.node] * t.beam_gain[e.node])
            lam = self.s.wavelength_m(e.channel)
            post = g * processing_gain(self.s)
            nan = math.nan
            self.rows.append(
                (
                    10 * math.log10(g) - e.sinr_db if e.detected else nan,
                    post,
                    e.range_m - float(t.ranges_m[e.node]) if e.detected else nan,
                    float(range_crb_m(self.s, post)),
                    e.radial_velocity_mps - vr if e.detected else nan,
                    float(velocity_crb_mps(self.s, post, lam)),
                    e.sin_angle - u if e.detected else nan,
                    float(sin_angle_crb(self.s, post, lam)),
                    float(e.detected),
                )
            )


def _rows(scenario, policy, seed):
    c = _Collect(scenario, seed)
    run_trial(scenario, policy, seed=seed, observer=c)
    return np.array(c.rows)


@pytest.fixture(scope="module")
def detector_rows():
    """The quick profile as it is (12 dB median SINR at the detector), random matchings."""
    s = load_scenario("quick").with_frames(120)
    return np.concatenate([_rows(s, "random", seed) for seed in (11, 12)])


@pytest.fixture(scope="module")
def high_snr_rows():
    """The quick profile with 12 dB per sample: every pair detects at 20-70 dB."""
    s = scenario_from_dict(
        {"interference": {"sinr_reference": "per-sample", "bursty_channels": 1},
         "network": {"nodes": 3}, "channels": {"count": 5}, "run": {"frames": 60}},
        "quick-high-snr",
    )  # fmt: skip
    return _rows(s, "oracle", 11)


def test_detection_follows_post_integration_sinr(detector_rows):
    """At the detector reference the node misses weak echoes and sees strong ones: the
    probability of detection rises from nearly 0 below 5 dB to 1 above 20 dB."""
    a = detector_rows
    post_db = 10 * np.log10(a[:, 1])
    det = a[:, 8] > 0
    assert det[post_db < 5].mean() < 0.05
    assert 0.2 < det[(post_db >= 10) & (post_db < 14)].mean() < 0.8
    assert det[post_db >= 20].mean() > 0.98


def test_sinr_estimate_tracks_truth(detector_rows, high_snr_rows):
    for a in (detector_rows, high_snr_rows):
        strong = (a[:, 8] > 0) & (a[:, 1] >= 20)
        assert strong.sum() > 50
        assert np.median(np.abs(a[strong, 0])) < 0.5  # issue 2 asks for <= 1 dB
        assert abs(np.mean(a[strong, 0])) < 0.3  # no high-SINR underestimate


@pytest.mark.parametrize("col", [2, 4, 6], ids=["range", "radial-velocity", "sin-angle"])
@pytest.mark.parametrize("which", ["detector", "high-snr"])
def test_errors_near_crb(detector_rows, high_snr_rows, col, which):
    """RMS error over RMS Cramer-Rao bound near 1 where post-integration SINR >= 13 dB, in
    the detection-limited regime and at high SNR (no error floor at the highest SINR)."""
    a = detector_rows if which == "detector" else high_snr_rows
    strong = (a[:, 8] > 0) & (10 * np.log10(a[:, 1]) >= 13)
    assert strong.sum() > 50
    err, crb = a[strong, col], a[strong, col + 1]
    ratio = np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(crb**2))
    assert 0.7 < ratio < 1.3
    assert np.mean((err / crb) ** 2) < 2.0


def test_range_unbiased_at_fractional_delays(quick):
    """Noise-free-ish echoes at fractional delays: no bias from the gate cutting the pulse's
    band-limited tails (the ML is normalised by the in-gate energy)."""
    s = quick
    r = s.radar
    proc = NodeProcessor(s)
    nfft = int(2 ** np.ceil(np.log2(2 * r.gate_samples)))
    rng = np.random.default_rng(0)
    errs = []
    for d in np.linspace(18.0, 26.0, 17):
        pulse = delayed_pulses(s.pulse_samples, nfft, np.array([d]), r.gate_samples)[0]
        one = np.outer(np.exp(-2j * np.pi * 0.1 * np.arange(r.dwell_pulses)), pulse)
        noise = rng.standard_normal((2, r.dwell_pulses, r.gate_samples, 2)) * 1e-4
        y = np.stack([one, one]) + (noise[..., 0] + 1j * noise[..., 1])
        q, scale = quantize(y)
        listen, lscale = quantize(np.zeros((s.channels.count, 8), np.complex64))
        est = proc.process(IQBlock(0, 0, 0, 0, 0.0, q, scale, listen, lscale))
        errs.append(est.range_m / s.range_bin_m - d)
    assert np.max(np.abs(errs)) < 1e-3  # cells; the unnormalised ML was off by ~2.6e-3


def _emulator_and_gates(s, seed):
    """An emulator on synthesised interference, and for frame k the gates and beams placed
    on the true target (a perfect track)."""
    geo = make_geometry(s, seed)
    emu = Emulator(s, seed, geo, SynthesizedInterference(s, seed, geo))
    footprint = Footprint.of(s)

    def gates_at(k: int) -> tuple[list[int], np.ndarray]:
        t = (k + 0.5) * s.frame_s
        gates = [footprint.gate_start(float(r)) for r in geo.ranges_m(t)]
        return gates, geo.bearings_rad(geo.target_at(t))

    return emu, gates_at


def test_beam_pattern_and_monopulse_angle(quick):
    """Steering the beam off the target by a known u loses sinc^4(D u / lambda) of the echo
    power (measured as the change of the node's SINR estimate) and the monopulse estimate
    returns u, unambiguous across the main lobe (to 0.9 of the first null)."""
    s = scenario_from_dict({"interference": {"sinr_reference": "per-sample",
                                             "median_sinr_db": 25.0}}, "strong")  # fmt: skip
    emu, gates_at = _emulator_and_gates(s, seed=3)
    proc = NodeProcessor(s)
    gates, on_target = gates_at(10)
    channels = list(range(s.network.nodes))
    base = proc.process_many(emu.step(10, channels, gates, on_target).blocks)
    lam = np.array([s.wavelength_m(c) for c in channels])
    checked = 0
    for frac in (-0.6, -0.3, 0.2, 0.5, 0.9):
        u = frac * lam / antenna.aperture_m(s)  # per node, a fraction of the first null
        pointing = on_target - np.arcsin(u)  # the target sits at u off the new pointing
        out = emu.step(10, channels, gates, pointing)
        want = antenna.two_way_gain(s, u, lam)
        assert np.allclose(out.truth.beam_gain, want)
        assert [b.pointing_rad for b in out.blocks] == pointing.tolist()
        for m, e in enumerate(proc.process_many(out.blocks)):
            if not e.detected or e.post_sinr_db < 25:
                continue
            checked += 1
            loss_db = e.sinr_db - base[m].sinr_db
            assert loss_db == pytest.approx(10 * np.log10(want[m]), abs=0.3)
            assert e.sin_angle == pytest.approx(u[m], abs=4 * e.sin_angle_sigma)
    assert checked >= 18


def test_collision_flagged_and_true_sinr_drops(quick):
    """Nodes 0 and 1 share channel 0: the other's pulses (direct path at a random offset per
    pulse, plus their clutter-scattered floor over the whole PRI) drop the true SINR by more
    than 6 dB in every shared frame (about 10 dB here: at the detector reference the
    channel's own interference is as strong as the other node's clutter-scattered pulses)
    and both nodes flag it; node 2, alone, never flags."""
    s = quick
    emu, gates_at = _emulator_and_gates(s, seed=5)
    proc = NodeProcessor(s)
    for k in range(12):
        gates, pointing = gates_at(k)
        out = emu.step(k, [0, 0, 1], gates, pointing)
        assert out.truth.collided.tolist() == [True, True, False]
        drop_db = 10 * np.log10(out.truth.sinr[:2, 0] / out.truth.chosen_sinr[:2])
        flags = [proc.process(out.blocks[m]).collided for m in range(3)]
        assert flags == [True, True, False]
        assert np.all(drop_db > 6.0), drop_db
        clean = emu.step(k, [0, 1, 2], gates, pointing)
        assert not any(proc.process(clean.blocks[m]).collided for m in range(3))


def test_batched_processing_is_bit_identical_to_one_block_at_a_time(quick):
    """The in-process engine runs all nodes' DSP in one batched call, a distributed node
    one block at a time: both must give identical estimates, whatever the batch holds
    (detections, collisions, a gate away from the target with nothing in it)."""
    s = quick
    emu, gates_at = _emulator_and_gates(s, seed=9)
    proc = NodeProcessor(s)
    blocks = []
    for k in range(6):
        gates, pointing = gates_at(k)
        blocks += emu.step(k, [0, 0, 1], gates, pointing).blocks  # nodes 0 and 1 collide
        gates[2] = 0 if gates[2] > s.pri_samples // 2 else s.pri_samples - s.radar.gate_samples
        blocks += emu.step(k, [1, 2, 0], gates, pointing).blocks  # node 2's gate misses
    one_by_one = [proc.process(b) for b in blocks]
    assert any(e.collided for e in one_by_one)
    assert any(not e.detected for e in one_by_one)
    assert any(e.detected and not e.collided for e in one_by_one)
    for size in (2, 3, len(blocks)):
        batched = []
        for i in range(0, len(blocks), size):
            batched += proc.process_many(blocks[i : i + size])
        assert batched == one_by_one


def test_paper_dwell_of_512_pulses_runs_and_resolves_velocity():
    """The paper's own dwell (all 512 pulses of the frame) is admitted and runs: the
    envelope follows the range walk (1.4 range cells over the dwell at 200 m/s), which the
    node does not compensate, so its range and velocity errors are up to 2x their bounds;
    the velocity errors stay 8x below the best that 32 pulses could reach at the same
    per-sample SINR (a 16x coarser cell and 12 dB less integration: a 64x larger bound)."""
    s = scenario_from_dict(
        {"radar": {"dwell_pulses": 512}, "network": {"nodes": 3}, "channels": {"count": 5},
         "interference": {"sinr_reference": "per-sample", "median_sinr_db": -15.0},
         "run": {"frames": 20}}, "dwell-512",
    )  # fmt: skip
    a = _rows(s, "oracle", 2)
    det = (a[:, 8] > 0) & (10 * np.log10(a[:, 1]) >= 13)
    assert det.sum() >= 30
    for col in (2, 4):
        ratio = np.sqrt(np.mean(a[det, col] ** 2)) / np.sqrt(np.mean(a[det, col + 1] ** 2))
        assert 0.7 < ratio < 2.5, col
    crb_32 = a[det, 5] * 16 * 4  # the bound at 32 pulses: 16x the cell, 4x (sqrt 16) the SINR
    assert np.sqrt(np.mean(a[det, 4] ** 2)) < np.sqrt(np.mean(crb_32**2)) / 8
