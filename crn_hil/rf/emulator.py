"""RF front-end emulator: per frame, the IQ every node receives on its chosen channel.

y = echo (radar equation, true delay and Doppler per pulse, through the steered beam) + the
channel's interference (from an ``InterferenceSource``) + thermal noise + other nodes' pulses
on a collision. Each node receives on the two halves of its aperture (crn_hil.rf.antenna),
its beam steered to the pointing direction it is given with its range gate. Stop-and-hop
within a pulse; the range is re-evaluated every pulse of the dwell for the carrier phase
(Doppler) and, where the target can walk more than a tenth of a range cell during the dwell
(speed x dwell > range cell / 10, e.g. the paper's 512-pulse dwell), for the envelope delay
too; below that the envelope sits at the mid-dwell delay (delay error under 0.05 cell at
the dwell's ends, symmetric about its middle). The receiver is band-limited to the sampled
band (fractional delays are spectral phase ramps).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from crn_hil.errors import ScenarioError
from crn_hil.messages import IQBlock
from crn_hil.rf import antenna
from crn_hil.rf.geometry import Geometry, frame_mid_s
from crn_hil.rf.interference import InterferenceSource, TapeFrame
from crn_hil.rf.iq import complex_gaussian, quantize_many
from crn_hil.rf.radar_equation import direct_path_power_w, echo_power_w
from crn_hil.rf.waveform import delayed_pulses, lfm_pulse
from crn_hil.scenario import C_MPS, Scenario
from crn_hil.seeding import keyed_rng

_HALF_SIGNS = np.array([-1.0, 1.0])  # half 0 at -psi / 2, half 1 at +psi / 2


@dataclass(frozen=True, eq=False)
class FrameTruth:
    """Emulator truth for one frame (metrics only; never given to a node or the CC)."""

    frame: int
    target_m: np.ndarray
    target_velocity_mps: np.ndarray
    ranges_m: np.ndarray
    sinr: np.ndarray  # (M, N) true per-sample main-beam SINR, no collision, linear
    chosen_sinr: np.ndarray  # (M,) true main-beam SINR on the chosen channel, collisions included
    collided: np.ndarray  # (M,) bool
    # (M,) two-way power gain of each node's beam towards the true target (<= 1): the
    # received SINR is chosen_sinr * beam_gain
    beam_gain: np.ndarray


@dataclass(frozen=True, eq=False)
class EmulatorOutput:
    """A frame's IQ blocks (each with the gate and beam it was received on), tape and truth."""

    blocks: list[IQBlock]
    tape: TapeFrame
    truth: FrameTruth


@dataclass(frozen=True, eq=False)
class ReceiverDraws:
    """A frame's receiver draws: the cube's thermal noise (M, 2, P, G), the passive
    listening blocks quantised (M, N, S, 2) with their scales, and the echo phases (M,).
    Read-only: they are shared."""

    noise: np.ndarray
    listen_q: np.ndarray
    listen_scales: list[float]
    phi0: np.ndarray


class FrameCache:
    """Values made per frame, kept while they may be asked for again: frames from ``back``
    before the newest one made on. Emulators of runs with one scenario, seed and
    interference source (the policies of one trial) share one for their receiver draws,
    which depend on nothing else, so the draws are made once per frame for all of them."""

    def __init__(self, back: int = 1):
        self.back = back
        self._kept: dict[int, Any] = {}

    def get(self, frame: int, make: Callable[[], Any]) -> Any:
        """Frame ``frame``'s value, made by ``make()`` the first time it is asked for."""
        value = self._kept.get(frame)
        if value is None:
            value = make()
            self._kept = {f: v for f, v in self._kept.items() if f >= frame - self.back}
            self._kept[frame] = value
        return value


def true_sinr_matrix(
    scenario: Scenario, geometry: Geometry, tape: TapeFrame, target_m: np.ndarray, lam_sq
) -> tuple[np.ndarray, np.ndarray]:
    """(M, N) true per-sample SINR without collisions, and the (M,) true ranges, with the
    target at ``target_m`` (its mid-frame position); ``lam_sq`` (1, N) holds the channels'
    squared wavelengths."""
    ranges = geometry.ranges_to(target_m)
    echo = echo_power_w(scenario, ranges[:, None], 1.0) * lam_sq
    return echo / (tape.interference_power_w + scenario.noise_power_w), ranges


def _check_motion(scenario: Scenario, geometry: Geometry) -> None:
    """The geometry's target path is the scenario's kind of path (a geometry read back
    without its waypoints would otherwise fly the target straight on, silently)."""
    t = scenario.target
    same = geometry.motion == t.motion
    if same and t.motion == "waypoints":
        same = np.array_equal(geometry.waypoints_m, np.array(t.waypoints_m).reshape(-1, 2))
        same = same and geometry.turn_accel_mps2 == t.turn_accel_mps2 and geometry.loop == t.loop
    if not same:
        raise ScenarioError(
            f'the geometry\'s target path (motion = "{geometry.motion}") is not the '
            f'scenario\'s ([target] motion = "{t.motion}"): the emulator needs a geometry '
            "that carries the scenario's path (a recording's /truth/geometry with its motion, "
            "waypoints_m, turn_accel_mps2 and loop)"
        )


class Emulator:
    """Builds every node's received IQ for a frame; ``step`` depends only on its inputs."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        geometry: Geometry,
        source: InterferenceSource,
        draws: FrameCache | None = None,
    ):
        """``draws``: shared with other emulators of this scenario, seed and source (default
        this emulator's own)."""
        self.s = scenario
        self.seed = seed
        self.geo = geometry
        self.source = source
        _check_motion(scenario, geometry)
        r = scenario.radar
        self.P = r.dwell_pulses
        self.G = r.gate_samples
        self.L = scenario.pulse_samples
        self.nfft = int(2 ** np.ceil(np.log2(2 * self.G)))
        self.pulse_offsets_s = (np.arange(self.P) - (self.P - 1) / 2) * r.pri_s
        self.lam = np.array([scenario.wavelength_m(n) for n in range(scenario.channels.count)])
        self._lam_sq = self.lam[None, :] ** 2
        self._aperture = antenna.Aperture.of(scenario)
        self._rows = np.arange(scenario.network.nodes)
        self._pulse = lfm_pulse(self.L)
        self._clutter_gain = 10 ** (r.collision_clutter_db / 10)
        walk_m = scenario.target.speed_mps * self.P * r.pri_s
        self.per_pulse_envelope = walk_m > 0.1 * scenario.range_bin_m
        self._tapes = FrameCache()
        self._sinr = FrameCache()
        self._draws = FrameCache() if draws is None else draws

    def tape(self, frame: int) -> TapeFrame:
        """The source's frame, kept for one more frame (the oracle looks one frame ahead)."""
        return self._tapes.get(frame, lambda: self.source.frame(frame))

    def _truth(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(true SINR (M, N), true ranges (M,), mid-frame target position (2,), read-only)
        of ``frame``, kept with its tape frame: the step and its truth share the position."""
        return self._sinr.get(frame, lambda: self._make_truth(frame))

    def _make_truth(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        target = self.geo.target_at(frame_mid_s(self.s, frame))
        target.setflags(write=False)
        sinr, ranges = true_sinr_matrix(self.s, self.geo, self.tape(frame), target, self._lam_sq)
        return sinr, ranges, target

    def true_sinr(self, frame: int) -> np.ndarray:
        """(M, N) true SINR of ``frame`` without collisions (truth, for the oracle and metrics)."""
        return self._truth(frame)[0]

    def _beam(self, ch: np.ndarray, bearing_rad: np.ndarray, pointing_rad: np.ndarray):
        """(two-way power gain, per-half two-way voltage, half-1 phase psi) per node."""
        lam = self.lam[ch]
        u = antenna.offset_sine(bearing_rad, pointing_rad)
        front = antenna.in_front(bearing_rad, pointing_rad)
        ap = self._aperture
        whole = ap.one_way(u, lam)
        volt = whole * ap.half_one_way(u, lam) * front
        return whole**4 * front, volt, ap.half_phase(u, lam)

    def _add_echoes(
        self,
        y: np.ndarray,
        ch: np.ndarray,
        gates: np.ndarray,
        frame: int,
        amp,
        phi0,
        pointing,
        mid: np.ndarray,
    ) -> np.ndarray:
        """Add every node's echo to its cube ``y[m]`` (2, P, G), all nodes at once; return
        the two-way beam power gains (M,). ``mid`` is the target's mid-frame position.

        ``amp`` (M,) is the main-beam amplitude per half, sqrt(P_y / 2). The carrier phase
        follows the true range pulse by pulse (Doppler), the envelope delay too where the
        range walk is not negligible (module docstring); the beam pattern is taken at the
        mid-dwell bearing."""
        s, geo = self.s, self.geo
        lam = self.lam[ch]  # (M,)
        t_mid = frame_mid_s(s, frame)
        pos = geo.target_at(t_mid + self.pulse_offsets_s)  # (P, 2)
        rng_m = np.hypot(
            pos[None, :, 0] - geo.nodes_m[:, 0, None], pos[None, :, 1] - geo.nodes_m[:, 1, None]
        )  # (M, P)
        if self.per_pulse_envelope:
            delay = 2 * rng_m / C_MPS * s.sample_rate_hz - gates[:, None]  # (M, P)
            pulse = delayed_pulses(self.L, self.nfft, delay.ravel(), self.G)
            pulse = pulse.reshape(len(ch), self.P, self.G)
        else:
            r_mid = np.hypot(mid[0] - geo.nodes_m[:, 0], mid[1] - geo.nodes_m[:, 1])
            delay = 2 * r_mid / C_MPS * s.sample_rate_hz - gates  # (M,)
            pulse = delayed_pulses(self.L, self.nfft, delay, self.G)[:, None]  # (M, 1, G)
        gain, volt, psi = self._beam(ch, geo.bearings_rad(mid), pointing)
        # half 0 sees the echo at phase -psi / 2, half 1 at +psi / 2
        phase = phi0[:, None] - 4 * np.pi * rng_m / lam[:, None] - 0.5 * psi[:, None]
        carrier = (np.exp(1j * phase) * (amp * volt)[:, None]).astype(np.complex64)  # (M, P)
        one = carrier[:, :, None] * pulse  # (M, P, G): half 0
        y[:, 0] += one
        one *= np.exp(1j * psi).astype(np.complex64)[:, None, None]
        y[:, 1] += one
        return gain

    def _collision(
        self, victim: int, other: int, channel: int, gate: int, frame: int, pointing: float
    ) -> np.ndarray:
        """Another node's pulses at the victim: unsynchronised PRIs, so a random fast-time
        offset per pulse, with direct-path power through both sidelobes; plus the same
        pulses scattered by the distributed clutter, which arrive spread over the whole PRI
        and are modelled as white noise ``collision_clutter_db`` below the direct path (so a
        collision always raises the floor, whether or not a direct pulse lands in the gate)."""
        s, geo = self.s, self.geo
        lam = float(self.lam[channel])
        d_vec = geo.nodes_m[other] - geo.nodes_m[victim]
        amp = np.sqrt(direct_path_power_w(s, float(np.hypot(*d_vec)), lam))
        rng = keyed_rng(self.seed, "collision", other, victim, frame)
        offsets = rng.integers(0, s.pri_samples, self.P) - gate
        phases = (amp * np.exp(1j * rng.uniform(0, 2 * np.pi, self.P))).astype(np.complex64)
        cube = np.zeros((self.P, self.G), dtype=np.complex64)
        pulse = self._pulse
        for p in np.nonzero((offsets > -self.L) & (offsets < self.G))[0]:
            o = int(offsets[p])
            lo, hi = max(o, 0), min(o + self.L, self.G)
            cube[p, lo:hi] = phases[p] * pulse[lo - o : hi - o]
        u = antenna.offset_sine(np.arctan2(d_vec[1], d_vec[0]), pointing)
        psi = float(self._aperture.half_phase(u, lam))
        halves = np.exp(0.5j * psi * _HALF_SIGNS).astype(np.complex64)
        out = complex_gaussian(rng, (2, self.P, self.G), amp**2 * self._clutter_gain)
        out += halves[:, None, None] * cube[None]
        return out

    def step(
        self,
        frame: int,
        channels: Sequence[int],
        gates: Sequence[int],
        pointing_rad: Sequence[float],
        echo_scale: Sequence[float] | None = None,
    ) -> EmulatorOutput:
        """Every node's IQ block of ``frame``: node m transmits on ``channels[m]``, its gate
        starts at fast-time sample ``gates[m]`` and its beam points at azimuth
        ``pointing_rad[m]`` (rad, counter-clockwise from +x). ``echo_scale`` (default all
        1) scales each node's target echo in amplitude: 0 removes the target (the H0 blocks
        of a detection test); the rest of the block is unchanged."""
        s = self.s
        tape = self.tape(frame)
        sinr, ranges, target = self._truth(frame)
        self._check_range(frame, ranges)
        noise_w = s.noise_power_w
        m_count = s.network.nodes
        ch = np.array([int(c) for c in channels])
        gt = np.array([int(g) for g in gates])
        pointing = np.array([float(a) for a in pointing_rad])
        rows = self._rows
        i_w = tape.interference_power_w[rows, ch]
        p_y = sinr[rows, ch] * (i_w + noise_w)
        draws = self._draws.get(frame, lambda: self._receiver_draws(frame, tape))
        phi0 = draws.phi0
        amp_i = np.sqrt(tape.node_gain[rows, ch]).astype(np.float32)
        y = tape.cubes.take(ch, axis=0)
        y *= amp_i[:, None, None, None]
        y += draws.noise
        amp = np.sqrt(p_y / 2)
        if echo_scale is not None:
            amp = amp * np.array([float(a) for a in echo_scale])
        beam_gain = self._add_echoes(y, ch, gt, frame, amp, phi0, pointing, target)
        p_coll = np.zeros(m_count)
        collided = np.zeros(m_count, dtype=bool)
        chl = ch.tolist()
        for m in range(m_count):
            for j in range(m_count):
                if j != m and chl[j] == chl[m]:
                    c = self._collision(m, j, chl[m], int(gt[m]), frame, pointing[m])
                    p_coll[m] += float(np.vdot(c[0], c[0]).real) / (self.P * self.G)
                    y[m] += c
                    collided[m] = True
        t_mid = frame_mid_s(s, frame)
        truth = FrameTruth(
            frame=frame,
            target_m=target,
            target_velocity_mps=self.geo.velocity_at(t_mid),
            ranges_m=ranges,
            sinr=sinr,
            chosen_sinr=p_y / (i_w + noise_w + p_coll),
            collided=collided,
            beam_gain=beam_gain,
        )
        blocks = self._blocks(frame, ch, gt, pointing, y, draws)
        return EmulatorOutput(blocks, tape, truth)

    def _receiver_draws(self, frame: int, tape: TapeFrame) -> ReceiverDraws:
        m_count = self.s.network.nodes
        # one generator per frame, drawn in a fixed order (cube noise, listening noise, echo
        # phases); node m always takes slice m of each draw
        rng = keyed_rng(self.seed, "receiver", frame)
        noise = complex_gaussian(rng, (m_count, 2, self.P, self.G), self.s.noise_power_w)
        listen_q, listen_scales = quantize_many(self._listen(tape, rng))
        phi0 = rng.uniform(0, 2 * np.pi, m_count)
        for a in (noise, listen_q, phi0):
            a.setflags(write=False)
        return ReceiverDraws(noise, listen_q, listen_scales, phi0)

    def _check_range(self, frame: int, ranges_m: np.ndarray) -> None:
        """Refuse an echo that would fold: the scenario's checks keep every path of a
        validated scenario inside the range; a hand-built geometry may not be."""
        far = int(np.argmax(ranges_m))
        if ranges_m[far] > self.s.max_range_m:
            raise ScenarioError(
                f"frame {frame}: the target is {ranges_m[far] / 1e3:.2f} km from node {far}, "
                f"beyond the {self.s.max_range_m / 1e3:.2f} km it ranges without ambiguity; "
                "keep the target path within range of every node"
            )

    @staticmethod
    def _blocks(frame, ch, gt, pointing, y: np.ndarray, draws: ReceiverDraws) -> list[IQBlock]:
        cube_q, cube_scales = quantize_many(y)
        listen_q, listen_scales = draws.listen_q, draws.listen_scales
        return [
            IQBlock(
                frame=frame,
                node=m,
                channel=c,
                gate_start=g,
                pointing_rad=a,
                cube=cube_q[m],
                cube_scale=cube_scales[m],
                listen=listen_q[m],
                listen_scale=listen_scales[m],
            )
            for m, (c, g, a) in enumerate(
                zip(ch.tolist(), gt.tolist(), pointing.tolist(), strict=True)
            )
        ]

    def _listen(self, tape: TapeFrame, rng: np.random.Generator) -> np.ndarray:
        """Passive listening, (M, N, S): the first S samples of each channel's interference
        (subarray 0) as each node receives it, plus fresh thermal noise."""
        m_count, n_ch = self.s.network.nodes, self.s.channels.count
        samples = self.s.detection.listen_samples
        out = complex_gaussian(rng, (m_count, n_ch, samples), self.s.noise_power_w)
        amp = np.sqrt(tape.node_gain).astype(np.float32)[:, :, None]
        out += tape.cubes[None, :, 0].reshape(1, n_ch, -1)[:, :, :samples] * amp
        return out
