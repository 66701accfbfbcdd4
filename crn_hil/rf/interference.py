"""Interference sources: what every node would receive in every channel, every frame.

Two implementations share the ``InterferenceSource`` protocol: ``SynthesizedInterference``
(drawn from the trial seed, calibrated to the scenario's median SINR) and, in the replay
module, a tape read back from a recording. The emulator cannot tell them apart.

Model. Channel n carries one interference waveform per frame (complex white Gaussian over
the band, independent per receive subarray since the interference has no strong
directional component). Node m receives it with power gain ``node_gain[m, n]``, so one
tape cube per channel serves every node. The channel's level (W, at unit gain) is
``10^((base_n + drift_n(t) + burst_n(k) + offset)/10)``: a fixed base spread over
``spread_db``, a slow sinusoidal drift, on/off primary-user bursts on some channels, and
one calibration offset solved so the median true SINR over all nodes, channels and frames
equals ``median_sinr_db`` where ``sinr_reference`` reads it: at the detector (per-sample
SINR times the cube's processing gain, the default) or per sample. The SINR is the
main-beam one (the beam pointed at the target).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np

from crn_hil.errors import ScenarioError
from crn_hil.rf.geometry import Geometry, frame_mid_s
from crn_hil.rf.iq import complex_gaussian, quantize_many
from crn_hil.rf.radar_equation import echo_power_w, reference_gain
from crn_hil.scenario import Scenario
from crn_hil.seeding import keyed_rng


@dataclass(frozen=True)
class TapeFrame:
    """One frame of the interference tape.

    ``iq``: int16 (N, 2, P, G, 2) — channel, subarray, pulse, gate sample, I/Q;
    ``scale``: (N,) V/count; ``level_w``: (N,) model interference power at unit gain;
    ``node_gain``: (M, N) power gain of channel n's interference at node m.
    """

    frame: int
    iq: np.ndarray
    scale: np.ndarray
    level_w: np.ndarray
    node_gain: np.ndarray

    @cached_property
    def cubes(self) -> np.ndarray:
        """Dequantised cubes of every channel, complex64 (N, 2, P, G), read-only."""
        scale = self.scale.astype(np.float32)[:, None, None, None, None]
        values = self.iq.astype(np.float32)
        values *= scale
        out = values.view(np.complex64)[..., 0]
        out.setflags(write=False)
        return out

    @cached_property
    def interference_power_w(self) -> np.ndarray:
        """(M, N) model interference power at every node in every channel."""
        return self.node_gain * self.level_w[None, :]


class InterferenceSource(Protocol):
    """Yields the tape frame by frame."""

    def frame(self, k: int) -> TapeFrame: ...


def _channel_levels_db(scenario: Scenario, seed: int, frames: int) -> np.ndarray:
    """Uncalibrated levels (N, K) in dB: base spread + drift + bursts."""
    inter = scenario.interference
    n_ch = scenario.channels.count
    order = keyed_rng(seed, "channel-order").permutation(n_ch)
    base = np.linspace(-inter.spread_db / 2, inter.spread_db / 2, n_ch)[order]
    t = (np.arange(frames) + 0.5) * scenario.frame_s
    levels = np.empty((n_ch, frames))
    drift_rng = keyed_rng(seed, "drift")
    periods = inter.drift_period_s * drift_rng.uniform(0.5, 1.5, n_ch)
    phases = drift_rng.uniform(0, 2 * np.pi, n_ch)
    bursty = set(keyed_rng(seed, "bursty-channels").permutation(n_ch)[: inter.bursty_channels])
    p_on = 1.0 / inter.burst_off_frames
    p_off = 1.0 / inter.burst_on_frames
    for n in range(n_ch):
        levels[n] = base[n] + inter.drift_db * np.sin(2 * np.pi * t / periods[n] + phases[n])
        if n in bursty:
            u = keyed_rng(seed, "bursts", n).random(frames)
            on = False
            state = np.zeros(frames, dtype=bool)
            for k in range(frames):
                on = (u[k] >= p_off) if on else (u[k] < p_on)
                state[k] = on
            levels[n] += inter.burst_db * state
    return levels


def _node_gain_db(scenario: Scenario, seed: int, geometry: Geometry) -> np.ndarray:
    """(M, N) per-node gain in dB, zero mean over nodes for each channel."""
    inter = scenario.interference
    m, n = scenario.network.nodes, scenario.channels.count
    rng = keyed_rng(seed, "node-gain")
    if inter.ordering:
        g = rng.uniform(-inter.node_variation_db, inter.node_variation_db, (m, n))
    else:
        # one primary user per channel somewhere over the area, free-space loss to each node
        area = scenario.network.area_m
        sources = rng.uniform(-0.25 * area, 1.25 * area, (n, 2))
        d2 = np.sum((geometry.nodes_m[:, None, :] - sources[None, :, :]) ** 2, axis=-1)
        g = -10 * np.log10(d2 + inter.interferer_standoff_m**2)
    return g - g.mean(axis=0, keepdims=True)


def true_echo_power(scenario: Scenario, geometry: Geometry, frames: int) -> np.ndarray:
    """(K, M, N) echo power with the true mid-frame range (emulator truth)."""
    t = np.array([frame_mid_s(scenario, k) for k in range(frames)])
    ranges = geometry.ranges_m(t)  # (K, M)
    lam = np.array([scenario.wavelength_m(n) for n in range(scenario.channels.count)])
    return echo_power_w(scenario, ranges[:, :, None], 1.0) * lam[None, None, :] ** 2


def calibrate_offset_db(
    echo_w: np.ndarray, levels_db: np.ndarray, gain_db: np.ndarray, noise_w: float, target_db: float
) -> float:
    """Offset (dB) added to every level so that median SINR over (k, m, n) = ``target_db``.

    ``echo_w`` (K, M, N) is the echo power scaled to the reference the target is read at
    (times the processing gain for the detector reference)."""
    from scipy.optimize import brentq  # ~0.3 s to import; reading a log never calibrates

    rel = 10 ** ((levels_db.T[:, None, :] + gain_db[None, :, :]) / 10)  # (K, M, N)

    def excess(offset_db: float) -> float:
        sinr = echo_w / (rel * 10 ** (offset_db / 10) + noise_w)
        return 10 * np.log10(np.median(sinr)) - target_db

    lo, hi = -400.0, 100.0
    if excess(hi) > 0:  # a very strong echo: look further up (the usual bracket is kept
        hi = 400.0  # otherwise, so the usual scenarios calibrate exactly as before)
    if excess(lo) < 0:  # noise alone already keeps the median below the target
        ceiling = excess(lo) + target_db
        raise ScenarioError(
            f"[interference] median_sinr_db = {target_db:g} cannot be reached: with no "
            f"interference at all the median SINR is {ceiling:.1f} dB (thermal noise); "
            f"choose a value below that"
        )
    if excess(hi) > 0:  # the echo outshines any interference level the model allows
        floor = excess(hi) + target_db
        raise ScenarioError(
            f"[interference] median_sinr_db = {target_db:g} cannot be reached: even with the "
            f"interference {hi:g} dB up the median SINR is {floor:.1f} dB; raise it, or lower "
            "[radar] tx_power_dbw / gain_db or [target] rcs_m2"
        )
    return float(brentq(excess, lo, hi, xtol=1e-6))


class SynthesizedInterference:
    """Interference drawn from the trial seed: the emulator's source in a live run."""

    def __init__(self, scenario: Scenario, seed: int, geometry: Geometry):
        self.scenario = scenario
        self.seed = seed
        frames = scenario.run.frames
        # Calibrated over a fixed window of frames, whatever the run length, so a shorter
        # run is a prefix of a longer one and a long run keeps the default's levels.
        window = scenario.interference.calibration_frames
        levels_db = _channel_levels_db(scenario, seed, max(frames, window))
        gain_db = _node_gain_db(scenario, seed, geometry)
        echo = true_echo_power(scenario, geometry, window) * reference_gain(scenario)
        self.offset_db = calibrate_offset_db(
            echo,
            levels_db[:, :window],
            gain_db,
            scenario.noise_power_w,
            scenario.interference.median_sinr_db,
        )
        self.levels_w = 10 ** ((levels_db[:, :frames] + self.offset_db) / 10)  # (N, K)
        self.node_gain = 10 ** (gain_db / 10)
        r = scenario.radar
        self._shape = (scenario.channels.count, 2, r.dwell_pulses, r.gate_samples)

    def frame(self, k: int) -> TapeFrame:
        level = self.levels_w[:, k]
        # one generator per frame; channel n always takes slice n
        rng = keyed_rng(self.seed, "interference", k)
        cubes = complex_gaussian(rng, self._shape, level[:, None, None, None])
        iq, scales = quantize_many(cubes)
        return TapeFrame(k, iq, np.array(scales), level.copy(), self.node_gain)


def received_interference(tape: TapeFrame, node: int, channel: int) -> np.ndarray:
    """Channel ``channel``'s interference as node ``node`` receives it: complex64 (2, P, G)."""
    amp = np.float32(np.sqrt(tape.node_gain[node, channel]))
    return tape.cubes[channel] * amp
