"""Detection performance measured from the node DSP (the paper's Fig. 2, Pd against Pfa).

For the worst, typical (median) and best node-channel pair of a scenario instance (by the
pair's mean true per-sample SINR over the run), the emulator builds IQ blocks of that node
on that channel at frames spread over the run, once with the target echo (H1) and once
without it (H0: ``echo_scale`` 0, the same interference and noise). The gate and the beam
are placed on the true target (a perfect track), so the curves are the detector's at the
pair's SINR. ``NodeProcessor.process`` decides on every block, and
``NodeProcessor.detection_statistic`` gives the CFAR statistic of every cell (the sum
beam's power over its local noise mean), which ``process`` compares with ``threshold``.
Sweeping the threshold:

* P_fa(t): fraction of all H0 cells whose statistic exceeds t (per cell, as the CFAR design
  ``detection.pfa`` is);
* P_d(t): fraction of H1 blocks whose largest statistic within +-1 range lag and +-2
  Doppler bins of the true target cell exceeds t.

The dot of each curve is the processor's own decision at its design threshold (fraction of
H1 blocks with ``detected``). A reference curve with the echo attenuated shows the shape
of the curve where detection is not certain. Pure; deterministic for (scenario, seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from crn_hil.dsp.node_processing import NodeProcessor
from crn_hil.rf.emulator import Emulator
from crn_hil.rf.footprint import Footprint
from crn_hil.rf.geometry import Geometry, frame_mid_s, make_geometry
from crn_hil.rf.interference import SynthesizedInterference
from crn_hil.rf.radar_equation import processing_gain
from crn_hil.scenario import C_MPS, Scenario


@dataclass
class _Case:
    """One node-channel pair and what its blocks gave."""

    name: str
    node: int
    channel: int
    echo_scale: float = 1.0
    reference: bool = False
    h1: list[float] = field(default_factory=list)  # largest statistic near the target
    h0: list[np.ndarray] = field(default_factory=list)  # every cell's statistic, no target
    detected: list[int] = field(default_factory=lambda: [0, 0])  # H1, H0 blocks detected
    sinr_db: list[float] = field(default_factory=list)
    agree: int = 0


def _pairs(sinr_db: np.ndarray) -> list[tuple[str, int, int]]:
    """(name, node, channel) of the worst, median and best mean true SINR."""
    mean = sinr_db.mean(axis=0)  # (M, N)
    flat = np.argsort(mean, axis=None, kind="stable")
    picks = {"worst": flat[0], "typical": flat[(flat.size - 1) // 2], "best": flat[-1]}
    return [(name, *map(int, np.unravel_index(i, mean.shape))) for name, i in picks.items()]


def _target_cell(s: Scenario, geo: Geometry, m: int, n: int, k: int, gate: int):
    """(fractional range lag, Doppler bin) of the true target in node m's block."""
    t = frame_mid_s(s, k)
    d = geo.target_at(t) - geo.nodes_m[m]
    r = float(np.hypot(*d))
    v_r = float(np.dot(d, geo.velocity_at(t))) / r
    nd = 2 * s.radar.dwell_pulses
    lag = 2 * r / C_MPS * s.sample_rate_hz - gate
    return lag, round(-2 * v_r * s.radar.pri_s / s.wavelength_m(n) * nd) % nd


def _measure(case: _Case, emu: Emulator, proc: NodeProcessor, ks: np.ndarray, blocks: int):
    """Build ``blocks`` H1/H0 block pairs of the case's pair and record what the DSP gives."""
    s, geo = emu.s, emu.geo
    footprint = Footprint.of(s)
    m, n = case.node, case.channel
    nd = 2 * s.radar.dwell_pulses
    others = [c for c in range(s.channels.count) if c != n]
    for i in range(blocks):
        k = int(ks[i % ks.size])
        # other nodes on other channels (no collision at node m), rotated per repetition
        channels = [others[(j + i // ks.size) % len(others)] for j in range(s.network.nodes)]
        channels[m] = n
        t = frame_mid_s(s, k)
        gates = [footprint.gate_start(float(x)) for x in geo.ranges_m(t)]
        pointing = geo.bearings_rad(geo.target_at(t))
        lag, dbin = _target_cell(s, geo, m, n, k, gates[m])
        for h, scale in ((1, case.echo_scale), (0, 0.0)):
            out = emu.step(k, channels, gates, pointing, echo_scale=[scale] * len(channels))
            block = out.blocks[m]
            est, stat = proc.process(block), proc.detection_statistic(block)
            case.agree += int(est.detected == bool(stat.max() > proc.threshold))
            case.detected[1 - h] += int(est.detected)
            if h:
                lo, hi = max(int(math.floor(lag)) - 1, 0), int(math.ceil(lag)) + 2
                rows = [(dbin + j) % nd for j in range(-2, 3)]
                case.h1.append(float(stat[rows][:, lo:hi].max()))
                case.sinr_db.append(10 * math.log10(out.truth.sinr[m, n]) + 20 * math.log10(scale))
            else:
                case.h0.append(stat.ravel())


def _curve(case: _Case, thresholds: np.ndarray, gain_db: float, threshold: float) -> dict:
    h0 = np.sort(np.concatenate(case.h0))
    h1 = np.array(case.h1)
    count = len(case.h1)
    sinr = float(np.mean(case.sinr_db))
    label = case.name
    if not case.reference:
        label = (
            f"{case.name}: node {case.node}, channel {case.channel}, SINR {sinr:.1f} dB "
            f"({sinr + gain_db:.1f} dB after integration)"
        )
    return {
        "label": label,
        "case": case.name,
        "node": case.node,
        "channel": case.channel,
        "reference": case.reference,
        "sinr_db": sinr,
        "post_sinr_db": sinr + gain_db,
        "pfa": (1.0 - np.searchsorted(h0, thresholds, side="right") / h0.size).tolist(),
        "pd": np.mean(h1[:, None] > thresholds[None, :], axis=0).tolist(),
        "design_pd": case.detected[0] / count,
        "design_block_false_alarm": case.detected[1] / count,
        "design_pfa_cell": float(np.mean(h0 > threshold)),  # 0: below the floor
        "processor_agrees": case.agree / (2 * count),
    }


def measure_roc(
    scenario: Scenario,
    seed: int,
    blocks: int = 200,
    reference_post_sinr_db: float | None = 13.0,
    points: int = 60,
) -> dict[str, Any]:
    """Measured (Pfa, Pd) curves for the worst, typical and best node-channel pair."""
    if blocks < 1:
        raise ValueError("blocks must be >= 1")
    geometry = make_geometry(scenario, seed)
    emu = Emulator(scenario, seed, geometry, SynthesizedInterference(scenario, seed, geometry))
    frames = scenario.run.frames
    ks = np.unique(np.linspace(0, frames - 1, min(blocks, frames)).round().astype(int))
    sinr_db = np.array([10 * np.log10(emu.true_sinr(int(k))) for k in ks])  # (F, M, N)
    gain_db = 10 * math.log10(processing_gain(scenario))
    pairs = _pairs(sinr_db)
    cases = [_Case(name, m, n) for name, m, n in pairs]
    if reference_post_sinr_db is not None:
        _, m, n = pairs[0]
        scale = 10 ** ((reference_post_sinr_db - float(np.mean(sinr_db[:, m, n])) - gain_db) / 20)
        name = f"reference: worst pair, echo {20 * math.log10(scale):.1f} dB"
        cases.append(_Case(name, m, n, scale, reference=True))
    proc = NodeProcessor(scenario)
    for case in cases:
        _measure(case, emu, proc, ks, blocks)
    pooled_h0 = np.sort(np.concatenate([h for c in cases for h in c.h0]))
    lo_t = max(float(np.quantile(pooled_h0, 0.5)), 1e-3)
    hi_t = max(float(pooled_h0[-1]), lo_t * 1.01)  # above it every P_fa is 0 (off the plot)
    thresholds = np.geomspace(lo_t, hi_t, points)
    return {
        "scenario": scenario.name,
        "seed": seed,
        "blocks": blocks,
        "thresholds": thresholds.tolist(),
        "design_pfa": scenario.detection.pfa,
        "design_threshold": proc.threshold,
        "pfa_floor": 1.0 / min(sum(h.size for h in c.h0) for c in cases),
        "cases": [_curve(c, thresholds, gain_db, proc.threshold) for c in cases],
    }
