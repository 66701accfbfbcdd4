"""Captured interference: a recorded spectrum (e.g. a SigMF capture) as the interference tape.

``CapturedInterference`` is an ``InterferenceSource``: the emulator cannot tell it from the
synthesised tape. It holds no generator at all; every tape frame is a function of the
capture's samples, so the same capture and scenario give the same bytes.

Time. The run clock starts (t = 0) at capture sample ``origin = H + round(start_s * rate)``,
where H is the channeliser's half length (a few microseconds), so the filter never reads
before the capture's first sample. Frame k's dwell is the P = ``dwell_pulses`` PRIs centred
on mid-frame, like the emulator's pulses: PRI p (p = 0..P-1) starts at

    t(k, p) = k * frame_s + ((frame_pulses - P) / 2 + p) * pri_s

and the tape's G = ``gate_samples`` samples of that pulse are the channel-rate samples
``round(t(k, p) * rate) + gate_offset + g`` (g = 0..G-1). One tape serves every node and
every gate position: the capture is not synchronised to any radar, so where a gate sits in
the PRI carries no information the tape could keep. Receive subarray 0 is the capture's
antenna 0; subarray 1 is antenna 1 of a two-antenna capture, or, for a single antenna, the
same channel ``max(PRI / 2, G)`` samples later (the gate heard half a PRI on, which is
independent of subarray 0 for noise-like interference, as in the synthesised model).
Frames the capture does not hold are refused unless ``loop`` is set; looping replays frames
0..F-1 of the capture, F = the whole frames it holds (frame k uses capture frame k mod F).
A run longer than the capture keeps its F frames once made (128 KiB each in the default
scenario), so each is channelised once however often the loop comes back to it.

Levels. Each channel's level in frame k is the measured mean power of its tape samples
(both subarrays, every pulse and gate sample), so the levels between channels and over time
are the capture's own. One offset turns capture units (full scale = 1) into watts:
``full_scale_dbw`` (the power of a unit-magnitude sample, from an absolute calibration of
the receiver) or, by default, the offset solved so that the median true SINR over nodes,
channels and the calibration window, read where the scenario's ``sinr_reference`` reads it
(at the detector by default), is the scenario's ``median_sinr_db``, exactly as the
synthesised tape is calibrated. The window is frames 0..min(calibration_frames, F)-1 and
never depends on the run length, so a shorter run is a prefix of a longer one.

Space. One antenna is heard alike by every node: ``node_gain`` is 1, which makes the
reward-ordering assumption hold exactly. A scenario with ``ordering = false`` needs
per-node gains (``node_gain_db``) on top of the capture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np

from crn_hil.errors import CaptureError
from crn_hil.rf.channeliser import ChannelBank, fixed_point
from crn_hil.rf.geometry import Geometry
from crn_hil.rf.interference import TapeFrame, calibrate_offset_db, true_echo_power
from crn_hil.rf.iq import quantize_many
from crn_hil.rf.radar_equation import reference_gain
from crn_hil.scenario import Scenario

# a silent channel still gets a finite level in dB for the calibration
_FLOOR_POWER = 1e-300


@dataclass(frozen=True, eq=False)
class CaptureStream:
    """One capture: ``components`` (S samples, C antennas, I/Q) of any real numeric dtype
    (int8/uint8/int16/.../float32/float64, any byte order; may be a memory map), sampled
    at ``sample_rate_hz`` around ``centre_hz``. Integers are read as fractions of full
    scale (unsigned ones about mid-scale), floats as they are."""

    components: np.ndarray
    sample_rate_hz: float
    centre_hz: float
    name: str = "capture"

    def __post_init__(self) -> None:
        c = self.components
        if c.ndim != 3 or c.shape[2] != 2 or c.dtype.kind not in "iuf":
            raise CaptureError(
                f"{self.name}: samples must be (samples, antennas, I/Q) of a real numeric type, "
                f"got shape {c.shape} of {c.dtype}"
            )
        if c.shape[1] not in (1, 2):
            raise CaptureError(
                f"{self.name} has {c.shape[1]} antennas; one or two are supported (a second "
                "antenna becomes the second receive subarray)"
            )

    @property
    def samples(self) -> int:
        return int(self.components.shape[0])

    @property
    def antennas(self) -> int:
        return int(self.components.shape[1])

    @property
    def duration_s(self) -> float:
        return self.samples / self.sample_rate_hz

    def band_hz(self) -> tuple[float, float]:
        half = self.sample_rate_hz / 2
        return self.centre_hz - half, self.centre_hz + half

    def read(self, antenna: int, lo: int, hi: int) -> tuple[np.ndarray, float]:
        """Samples [lo, hi) of one antenna in fixed point (``fixed_point``), zeros outside."""
        a, b = max(lo, 0), min(hi, self.samples)
        x, step = fixed_point(self.components[a:b, antenna])
        if (a, b) != (lo, hi):
            x = np.concatenate([np.zeros(a - lo, x.dtype), x, np.zeros(hi - b, x.dtype)])
        return x, step


def plan_channels(scenario: Scenario, streams: Sequence[CaptureStream]) -> list[int]:
    """For every channel, the index of the first stream whose band holds it whole."""
    ch = scenario.channels
    plan, missing = [], []
    for n in range(ch.count):
        lo = scenario.centre_hz(n) - ch.bandwidth_hz / 2
        hi = scenario.centre_hz(n) + ch.bandwidth_hz / 2
        # 1 Hz of slack for rates and frequencies written as decimal text
        hit = [i for i, s in enumerate(streams) if _holds(s.band_hz(), lo, hi)]
        if hit:
            plan.append(hit[0])
        else:
            missing.append(f"{n} ({lo / 1e9:.4f}-{hi / 1e9:.4f} GHz)")
    if missing:
        bands = ", ".join(
            f"{s.name}: {s.band_hz()[0] / 1e9:.4f}-{s.band_hz()[1] / 1e9:.4f} GHz" for s in streams
        )
        raise CaptureError(
            f"the capture does not cover channel {', '.join(missing)} (captured: {bands}); "
            "record a band that holds every channel, or give one capture per channel"
        )
    return plan


def _holds(band: tuple[float, float], lo: float, hi: float) -> bool:
    return band[0] <= lo + 1 and hi - 1 <= band[1]


@dataclass(frozen=True)
class DwellTiming:
    """Where frame k's tape samples sit, in channel-rate samples of the run clock."""

    frame_s: float
    pri_s: float
    rate_hz: float
    dwell_offset_pulses: float  # (frame_pulses - P) / 2
    pulses: int
    gate_samples: int
    gate_offset: int
    second_look: int  # single-antenna subarray 1: this many samples after subarray 0

    @classmethod
    def of(cls, scenario: Scenario, gate_offset: int = 0) -> DwellTiming:
        r = scenario.radar
        return cls(
            frame_s=scenario.frame_s,
            pri_s=r.pri_s,
            rate_hz=scenario.sample_rate_hz,
            dwell_offset_pulses=(r.frame_pulses - r.dwell_pulses) / 2,
            pulses=r.dwell_pulses,
            gate_samples=r.gate_samples,
            gate_offset=int(gate_offset),
            second_look=max(scenario.pri_samples // 2, r.gate_samples),
        )

    def gate_starts(self, k: int) -> np.ndarray:
        """(P,) channel-rate index of gate sample 0 of each dwell pulse of frame k."""
        t = k * self.frame_s + (self.dwell_offset_pulses + np.arange(self.pulses)) * self.pri_s
        return np.rint(t * self.rate_hz).astype(np.int64) + self.gate_offset

    def last_samples(self, frames: np.ndarray, antennas: int = 1) -> np.ndarray:
        """The last channel-rate index each frame reads (a single antenna's second look
        included)."""
        t = np.asarray(frames) * self.frame_s
        t = t + (self.dwell_offset_pulses + self.pulses - 1) * self.pri_s
        last_gate = np.rint(t * self.rate_hz).astype(np.int64) + self.gate_offset
        return last_gate + (self.second_look if antennas == 1 else 0) + self.gate_samples - 1


class CapturedInterference:
    """The interference tape from one wideband capture or one capture per channel.

    ``streams`` are tried in order for each channel (``plan_channels``). With
    ``full_scale_dbw`` None the levels are calibrated to the scenario's median SINR, which
    needs the trial's ``geometry`` (the echo powers); see the module text. ``offset_db``
    gives that offset when it is already solved for this trial (a distributed emulator
    takes the one its run was planned with) and skips the calibration pass.
    """

    def __init__(
        self,
        scenario: Scenario,
        streams: Sequence[CaptureStream],
        *,
        geometry: Geometry | None = None,
        loop: bool = False,
        full_scale_dbw: float | None = None,
        start_s: float = 0.0,
        gate_offset: int = 0,
        node_gain_db: np.ndarray | None = None,
        offset_db: float | None = None,
    ):
        self.scenario = scenario
        self.streams = list(streams)
        m, n = scenario.network.nodes, scenario.channels.count
        if node_gain_db is None:
            if not scenario.interference.ordering:
                raise CaptureError(
                    "[interference] ordering = false, but a capture is heard alike by every "
                    "node (the ordering assumption then holds exactly): set ordering = true, "
                    "or give per-node gains on top of the capture"
                )
            node_gain_db = np.zeros((m, n))
        if np.shape(node_gain_db) != (m, n):
            raise CaptureError(f"per-node gains must be (nodes, channels) = ({m}, {n})")
        self.node_gain = 10 ** (np.asarray(node_gain_db, dtype=np.float64) / 10)
        if start_s < 0:
            raise CaptureError(f"capture start {start_s:g} s is negative: give 0 or more")
        self.timing = DwellTiming.of(scenario, gate_offset)
        self.plan = plan_channels(scenario, self.streams)
        self._banks: dict[int, tuple[ChannelBank, list[int]]] = {}
        for i in sorted(set(self.plan)):
            s = self.streams[i]
            chs = [c for c in range(n) if self.plan[c] == i]
            offsets = np.array([scenario.centre_hz(c) - s.centre_hz for c in chs])
            start = int(round(start_s * s.sample_rate_hz))
            bank = ChannelBank(s.sample_rate_hz, scenario.sample_rate_hz, offsets, start=start)
            self._banks[i] = (bank, chs)
        self.capture_frames = self._frames_held()
        self.loop = loop
        self._check_length(scenario.run.frames)
        self._raw: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        # a looped run comes back to every capture frame: each is channelised once and kept
        self._keep_all = loop and scenario.run.frames > self.capture_frames
        if full_scale_dbw is not None:
            self.offset_db = float(full_scale_dbw)
        elif offset_db is not None:
            self.offset_db = float(offset_db)
        elif geometry is None:
            raise TypeError("calibrating to the median SINR needs the trial's geometry")
        else:
            self.offset_db = self._median_sinr_offset_db(geometry)
        self.reference = "median-sinr" if full_scale_dbw is None else "full-scale-dbw"

    @property
    def origins(self) -> dict[int, int]:
        """Stream index -> the capture sample at which the run clock starts (t = 0)."""
        return {i: bank.origin for i, (bank, _) in self._banks.items()}

    def _frames_held(self) -> int:
        """Whole frames every used stream holds from the run clock's start."""
        held = []
        for i, (bank, _) in self._banks.items():
            s = self.streams[i]
            last_ok = bank.last_output_within(s.samples)
            # the frame count is at most the duration over the frame, plus one
            upper = int(s.duration_s / self.timing.frame_s) + 2
            lasts = self.timing.last_samples(np.arange(upper), s.antennas)
            held.append(int(np.searchsorted(lasts, last_ok, side="right")))
        return min(held)

    def _check_length(self, frames: int) -> None:
        if self.capture_frames == 0:
            raise CaptureError(
                f"the capture holds no whole frame (shortest: {self._shortest()}); a frame's "
                f"dwell ends {self.timing.last_samples(0) / self.timing.rate_hz * 1e3:.3f} ms "
                "into it: use a longer capture"
            )
        if frames > self.capture_frames and not self.loop:
            raise CaptureError(
                f"the capture holds {self.capture_frames} frames ({self._shortest()}) but the "
                f"run has {frames}: use a longer capture, fewer frames, or loop the capture "
                "(--interference-loop)"
            )

    def _shortest(self) -> str:
        s = min((self.streams[i] for i in self._banks), key=lambda s: s.duration_s)
        return f"{s.name}, {s.duration_s:.4f} s"

    def _median_sinr_offset_db(self, geometry: Geometry) -> float:
        window = min(self.scenario.interference.calibration_frames, self.capture_frames)
        levels_db = np.empty((self.scenario.channels.count, window))
        for k in range(window):
            iq, scales = self._raw_frame(k)
            levels_db[:, k] = 10 * np.log10(np.maximum(_power(iq, scales), _FLOOR_POWER))
            if k < self.scenario.run.frames:
                self._raw[k] = (iq, scales)  # served once, then dropped
        return calibrate_offset_db(
            true_echo_power(self.scenario, geometry, window) * reference_gain(self.scenario),
            levels_db,
            10 * np.log10(self.node_gain),
            self.scenario.noise_power_w,
            self.scenario.interference.median_sinr_db,
        )

    def _raw_frame(self, kc: int) -> tuple[np.ndarray, np.ndarray]:
        """Capture frame kc at full scale 1: int16 (N, 2, P, G, 2) and (N,) scales."""
        t = self.timing
        n_ch = self.scenario.channels.count
        cube = np.empty((n_ch, 2, t.pulses, t.gate_samples), dtype=np.complex64)
        starts = t.gate_starts(kc)
        for i, (bank, chs) in self._banks.items():
            s = self.streams[i]
            if s.antennas == 1:
                rows = np.concatenate([starts, starts + t.second_look])
                y = bank.extract(partial(s.read, 0), rows, t.gate_samples)
                y = y.reshape(2, t.pulses, t.gate_samples, len(chs))
            else:
                y = np.stack(
                    [bank.extract(partial(s.read, a), starts, t.gate_samples) for a in (0, 1)]
                )
            cube[chs] = np.moveaxis(y, -1, 0)
        iq, scales = quantize_many(cube)
        return iq, np.array(scales)

    def frame(self, k: int) -> TapeFrame:
        if k < 0 or (k >= self.capture_frames and not self.loop):
            raise CaptureError(f"frame {k} is outside the capture's {self.capture_frames} frames")
        kc = k % self.capture_frames
        if self._keep_all:
            hit = self._raw.get(kc)
            if hit is None:
                hit = self._raw[kc] = self._raw_frame(kc)
                hit[0].setflags(write=False)  # shared by frames kc, kc + F, ...
        else:
            hit = self._raw.pop(k, None) if k == kc else None
        iq, raw_scales = hit if hit is not None else self._raw_frame(kc)
        amp = 10 ** (self.offset_db / 20)
        scales = np.array([float(np.float32(s * amp)) for s in raw_scales])
        return TapeFrame(k, iq, scales, _power(iq, scales), self.node_gain)


def _power(iq: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(N,) mean power of each channel's dequantised samples."""
    flat = iq.reshape(len(iq), -1).astype(np.float64)
    per_sample = np.einsum("ij,ij->i", flat, flat) / (flat.shape[1] // 2)
    return per_sample * np.asarray(scales, dtype=np.float64) ** 2
