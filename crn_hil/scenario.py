"""Scenarios: every default in one place, loaded from TOML and validated field by field.

A scenario file has one table per section below; any key left out takes the default.
Unknown sections or keys, wrong types and out-of-range values raise ``ScenarioError``
naming the field, the value and what is allowed; limits on products of fields
(``MAX_CALIBRATION_CELLS``, ``MAX_TAPE_SAMPLES``) bound the memory a run needs. Reading and
writing the files (profiles, bounded TOML reading, TOML writing) is ``scenario_files.py``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from crn_hil.errors import ScenarioError
from crn_hil.timebase import DEFAULT_START_TIME, utc_text
from crn_hil.trajectory import PathError, TargetPath

C_MPS = 299_792_458.0
BOLTZMANN = 1.380649e-23
MAX_NAME_CHARS = 200
#: calibration_frames x nodes x channels: the calibration holds a few float64 arrays of
#: this many cells (64 MiB each at the limit)
MAX_CALIBRATION_CELLS = 1 << 23
#: channels x 2 subarrays x dwell_pulses x gate_samples: one frame of the interference tape
#: (128 MiB as complex64 at the limit)
MAX_TAPE_SAMPLES = 1 << 24


def _f(default: Any, lo: float | None = None, hi: float | None = None, doc: str = "") -> Any:
    return field(default=default, metadata={"lo": lo, "hi": hi, "doc": doc})


def _choice(default: str, choices: tuple[str, ...], doc: str) -> Any:
    return field(default=default, metadata={"choices": choices, "doc": doc})


def _points(doc: str, lo: float, hi: float) -> Any:
    """A list of [x, y] pairs (a TOML array of 2-element arrays), each coordinate in [lo, hi]."""
    return field(default=(), metadata={"points": True, "lo": lo, "hi": hi, "doc": doc})


@dataclass(frozen=True)
class Network:
    nodes: int = _f(5, 1, 32, "radar nodes M")
    area_m: float = _f(10_000.0, 100.0, 1e6, "nodes uniform in [0, area_m]^2, drawn per trial")


@dataclass(frozen=True)
class Channels:
    count: int = _f(8, 1, 64, "channels N")
    first_start_hz: float = _f(2.34e9, 1e8, 1e11, "lower edge of channel 0")
    spacing_hz: float = _f(20e6, 1e5, 1e9, "start of channel n = first_start_hz + n * spacing_hz")
    bandwidth_hz: float = _f(20e6, 1e5, 1e9, "channel bandwidth = chirp sweep = complex rate")


@dataclass(frozen=True)
class Target:
    start_x_m: float = _f(0.0, -1e6, 1e6, "initial position x")
    start_y_m: float = _f(0.0, -1e6, 1e6, "initial position y")
    speed_mps: float = _f(200.0, 0.0, 3000.0, "constant speed")
    heading_deg: float = _f(
        45.0,
        -360.0,
        360.0,
        "constant-velocity heading, counter-clockwise from +x (45 = north-east); "
        "waypoint paths follow their legs instead",
    )
    rcs_m2: float = _f(100.0, 1e-6, 1e6, "radar cross section, isotropic, frequency-flat")
    motion: str = _choice(
        "constant-velocity",
        ("constant-velocity", "waypoints"),
        "constant-velocity: straight on at heading_deg; waypoints: the polyline from the "
        "start through waypoints_m, corners flown by in coordinated turns",
    )
    waypoints_m: tuple[tuple[float, float], ...] = _points(
        "waypoints [[x, y], ...] (motion = waypoints)", -1e6, 1e6
    )
    turn_accel_mps2: float = _f(
        20.0, 0.1, 1000.0, "lateral acceleration of the turns (radius speed^2 / accel)"
    )
    loop: bool = _f(False, doc="after the last waypoint fly on to the first and round again")


@dataclass(frozen=True)
class Radar:
    pri_s: float = _f(102.4e-6, 1e-6, 1e-2, "pulse repetition interval")
    frame_pulses: int = _f(512, 1, 65536, "PRIs per frame (the paper's CPI period)")
    dwell_pulses: int = _f(32, 2, 65536, "pulses processed coherently, centred on mid-frame")
    pulse_s: float = _f(1e-6, 1e-8, 1e-3, "LFM pulse length")
    tx_power_dbw: float = _f(20.0, -60.0, 90.0, "transmit power")
    gain_db: float = _f(30.0, 0.0, 60.0, "main-beam antenna gain (tx and rx)")
    sidelobe_gain_db: float = _f(10.0, -40.0, 60.0, "gain towards another node (collisions)")
    collision_clutter_db: float = _f(
        -10.0,
        -80.0,
        0.0,
        "a colliding node's clutter-scattered power, spread over the PRI, "
        "relative to its direct-path pulse power",
    )
    noise_figure_db: float = _f(5.0, 0.0, 30.0, "receiver noise figure; noise = kTB F at 290 K")
    gate_samples: int = _f(64, 8, 4096, "range-gate length in samples around the predicted range")


@dataclass(frozen=True)
class Interference:
    median_sinr_db: float = _f(
        12.0, -60.0, 80.0, "median true SINR (at sinr_reference) the levels are calibrated to"
    )
    sinr_reference: str = _choice(
        "detector",
        ("detector", "per-sample"),
        "where median_sinr_db is read: detector = after integration (per-sample SINR times "
        "the cube's processing gain); per-sample = per received sample, before it",
    )
    calibration_frames: int = _f(
        700, 1, 1_000_000, "frames 0..K-1 the median is taken over, whatever the run length"
    )
    spread_db: float = _f(14.0, 0.0, 60.0, "best-to-worst spread of the channels' mean levels")
    drift_db: float = _f(2.0, 0.0, 30.0, "amplitude of each channel's slow sinusoidal drift")
    drift_period_s: float = _f(30.0, 0.1, 1e5, "mean period of the drift")
    bursty_channels: int = _f(2, 0, 64, "channels with an on/off primary user")
    burst_db: float = _f(15.0, 0.0, 60.0, "level added while a primary user is on")
    burst_on_frames: float = _f(40.0, 1.0, 1e6, "mean on-duration of a burst")
    burst_off_frames: float = _f(400.0, 1.0, 1e6, "mean off-duration between bursts")
    ordering: bool = _f(True, doc="reward-ordering assumption: every node ranks channels alike")
    node_variation_db: float = _f(0.5, 0.0, 20.0, "ordering on: +- per-node spread of a level")
    interferer_standoff_m: float = _f(
        1000.0, 1.0, 1e6, "ordering off: interferer height above ground"
    )


@dataclass(frozen=True)
class Detection:
    pfa: float = _f(1e-6, 1e-12, 0.1, "CFAR design false-alarm probability per cell")
    guard_cells: int = _f(2, 0, 64, "CFAR guard cells each side (range and Doppler)")
    reference_cells: int = _f(8, 1, 256, "CFAR reference cells each side in range")
    collision_ratio_db: float = _f(
        1.5,
        0.5,
        60.0,
        "excess (pulse energy over median, gate floor over listening) that flags a collision",
    )
    listen_samples: int = _f(256, 8, 65536, "passive-listening samples per channel per frame")


@dataclass(frozen=True)
class Tracker:
    prior_position_sigma_m: float = _f(30.0, 0.1, 1e5, "prior cue error, position (per axis)")
    prior_velocity_sigma_mps: float = _f(5.0, 0.01, 1e4, "prior cue error, velocity (per axis)")
    process_noise: float = _f(
        0.5,
        0.0,
        1e6,
        "white-acceleration PSD q (m^2/s^3), a manoeuvre allowance q ~ a_max^2 * frame: "
        "0.5 allows about 3 m/s^2",
    )


@dataclass(frozen=True)
class Run:
    frames: int = _f(700, 1, 1_000_000, "frames K per trial")
    start_time: str = field(
        default=DEFAULT_START_TIME,
        metadata={"utc": True, "doc": "UTC start of frame 0 (ISO 8601): the recordings' clock"},
    )


SECTIONS: dict[str, type] = {
    "network": Network,
    "channels": Channels,
    "target": Target,
    "radar": Radar,
    "interference": Interference,
    "detection": Detection,
    "tracker": Tracker,
    "run": Run,
}


@dataclass(frozen=True)
class Scenario:
    name: str = "default"
    network: Network = field(default_factory=Network)
    channels: Channels = field(default_factory=Channels)
    target: Target = field(default_factory=Target)
    radar: Radar = field(default_factory=Radar)
    interference: Interference = field(default_factory=Interference)
    detection: Detection = field(default_factory=Detection)
    tracker: Tracker = field(default_factory=Tracker)
    run: Run = field(default_factory=Run)

    # Derived quantities (not stored in files)
    @property
    def frame_s(self) -> float:
        return self.radar.frame_pulses * self.radar.pri_s

    @property
    def sample_rate_hz(self) -> float:
        return self.channels.bandwidth_hz

    @property
    def pulse_samples(self) -> int:
        return int(round(self.radar.pulse_s * self.sample_rate_hz))

    @property
    def pri_samples(self) -> int:
        return int(round(self.radar.pri_s * self.sample_rate_hz))

    @property
    def range_bin_m(self) -> float:
        return C_MPS / (2.0 * self.sample_rate_hz)

    def centre_hz(self, channel: int) -> float:
        c = self.channels
        return c.first_start_hz + channel * c.spacing_hz + c.bandwidth_hz / 2.0

    def wavelength_m(self, channel: int) -> float:
        return C_MPS / self.centre_hz(channel)

    @property
    def max_range_m(self) -> float:
        """Farthest range whose whole echo arrives before the next pulse leaves:
        (PRI - pulse) * c / 2, the unambiguous range less one pulse length."""
        return (self.pri_samples - self.pulse_samples) * self.range_bin_m

    def target_path(self) -> TargetPath:
        """The target's path from the ``[target]`` section (raises PathError if unflyable)."""
        t = self.target
        hd = math.radians(t.heading_deg)
        velocity = (t.speed_mps * math.cos(hd), t.speed_mps * math.sin(hd))
        if t.motion == "constant-velocity":
            return TargetPath((t.start_x_m, t.start_y_m), velocity)
        return TargetPath(
            (t.start_x_m, t.start_y_m), velocity, t.waypoints_m, t.turn_accel_mps2, t.loop
        )

    @property
    def noise_power_w(self) -> float:
        return BOLTZMANN * 290.0 * self.sample_rate_hz * 10 ** (self.radar.noise_figure_db / 10)

    def with_frames(self, frames: int) -> Scenario:
        """The scenario run for ``frames`` frames (validated again: a longer run may carry
        the target out of range)."""
        out = dataclasses.replace(self, run=dataclasses.replace(self.run, frames=frames))
        _cross_checks(out)
        return out

    def with_start_time(self, start_time: str) -> Scenario:
        """The scenario with ``[run] start_time`` set (ISO 8601 with its zone)."""
        run = dataclasses.replace(self.run, start_time=utc_text(start_time, "--start-time"))
        return dataclasses.replace(self, run=run)

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario: every field, defaults filled in (written into outputs)."""
        out: dict[str, Any] = {"name": self.name}
        for sec in SECTIONS:
            out[sec] = dataclasses.asdict(getattr(self, sec))
        return out


def _shown(value: Any, limit: int = 40) -> str:
    """``repr(value)``, cut to ``limit`` characters (an error line stays short)."""
    text = (
        repr(value) if not isinstance(value, int) or value.bit_length() < 200 else "a huge integer"
    )
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_value(section: str, key: str, fdef: dataclasses.Field, value: Any) -> Any:
    where = f"[{section}] {key}"
    meta = fdef.metadata
    if "choices" in meta:
        if value not in meta["choices"]:
            allowed = " or ".join(f'"{c}"' for c in meta["choices"])
            raise ScenarioError(f"{where} = {value!r}: expected {allowed}")
        return value
    if meta.get("points"):
        return _check_points(where, value, meta["lo"], meta["hi"])
    if meta.get("utc"):
        return utc_text(value, where)
    want = (
        fdef.type
        if isinstance(fdef.type, type)
        else {"int": int, "float": float, "bool": bool}[str(fdef.type)]
    )
    if want is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where} = {_shown(value)}: expected true or false")
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{where} = {_shown(value)}: expected a number")
    if want is int:
        if isinstance(value, float) and not value.is_integer():
            raise ScenarioError(f"{where} = {_shown(value)}: expected a whole number")
        value = int(value)
    else:
        try:
            value = float(value)
        except OverflowError:
            raise ScenarioError(f"{where} = {_shown(value)}: too large for a number") from None
        if not math.isfinite(value):
            raise ScenarioError(f"{where} = {_shown(value)}: expected a finite number")
    lo, hi = meta.get("lo"), meta.get("hi")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ScenarioError(f"{where} = {_shown(value)} is out of range: allowed {lo} to {hi}")
    return value


def _check_points(where: str, value: Any, lo: float, hi: float) -> tuple:
    """A list of [x, y] number pairs -> a tuple of float pairs, each coordinate in [lo, hi]."""
    if not isinstance(value, list | tuple):
        raise ScenarioError(f"{where} = {value!r}: expected a list of [x, y] pairs")
    out = []
    for p in value:
        if (
            not isinstance(p, list | tuple)
            or len(p) != 2
            or any(isinstance(c, bool) or not isinstance(c, int | float) for c in p)
        ):
            raise ScenarioError(f"{where}: {p!r} is not an [x, y] pair of numbers")
        x, y = float(p[0]), float(p[1])
        if not all(math.isfinite(c) and lo <= c <= hi for c in (x, y)):
            raise ScenarioError(f"{where}: {p!r} is out of range: coordinates {lo} to {hi}")
        out.append((x, y))
    return tuple(out)


def _cross_checks(s: Scenario) -> None:
    if s.network.nodes > s.channels.count:
        raise ScenarioError(
            f"[network] nodes = {s.network.nodes} exceeds [channels] count = {s.channels.count}: "
            "a matching needs at least as many channels as nodes"
        )
    if s.radar.dwell_pulses > s.radar.frame_pulses:
        raise ScenarioError(
            f"[radar] dwell_pulses = {s.radar.dwell_pulses} exceeds frame_pulses = "
            f"{s.radar.frame_pulses}: the dwell must fit in the frame"
        )
    if s.pulse_samples < 2:
        raise ScenarioError(
            f"[radar] pulse_s = {s.radar.pulse_s}: the pulse must span at least 2 samples at "
            f"{s.sample_rate_hz:g} Hz"
        )
    if s.radar.gate_samples < 3 * s.pulse_samples:
        raise ScenarioError(
            f"[radar] gate_samples = {s.radar.gate_samples} must be at least 3 pulse lengths "
            f"({3 * s.pulse_samples} samples)"
        )
    if s.pulse_samples + s.radar.gate_samples > s.pri_samples:
        raise ScenarioError(
            f"[radar] gate_samples = {s.radar.gate_samples} plus the pulse must fit in one PRI "
            f"({s.pri_samples} samples)"
        )
    if s.interference.bursty_channels > s.channels.count:
        raise ScenarioError(
            f"[interference] bursty_channels = {s.interference.bursty_channels} exceeds "
            f"[channels] count = {s.channels.count}"
        )
    if s.channels.spacing_hz < s.channels.bandwidth_hz:
        raise ScenarioError(
            f"[channels] spacing_hz = {s.channels.spacing_hz:g} is less than bandwidth_hz = "
            f"{s.channels.bandwidth_hz:g}: channels must be orthogonal"
        )
    listen = s.detection.listen_samples
    if listen > s.radar.dwell_pulses * s.radar.gate_samples:
        raise ScenarioError(
            f"[detection] listen_samples = {listen} exceeds one dwell of the gate "
            f"({s.radar.dwell_pulses * s.radar.gate_samples} samples)"
        )
    _memory_checks(s)
    _check_path(s)


def _memory_checks(s: Scenario) -> None:
    """Limits on products of fields, so that a run's memory is bounded."""
    m, n = s.network.nodes, s.channels.count
    cells = s.interference.calibration_frames * m * n
    if cells > MAX_CALIBRATION_CELLS:
        raise ScenarioError(
            f"[interference] calibration_frames = {s.interference.calibration_frames} with {m} "
            f"nodes x {n} channels is {cells} calibration cells; at most "
            f"{MAX_CALIBRATION_CELLS} (here calibration_frames <= "
            f"{MAX_CALIBRATION_CELLS // (m * n)})"
        )
    samples = n * 2 * s.radar.dwell_pulses * s.radar.gate_samples
    if samples > MAX_TAPE_SAMPLES:
        raise ScenarioError(
            f"[radar] dwell_pulses = {s.radar.dwell_pulses} x gate_samples = "
            f"{s.radar.gate_samples} x 2 subarrays x {n} channels is {samples} tape samples per "
            f"frame; at most {MAX_TAPE_SAMPLES}: shorten the dwell or the gate"
        )


def _check_path(s: Scenario) -> None:
    """The target path can be flown, and every node can range and Doppler-process it
    without ambiguity for the whole run, wherever in the area the nodes are drawn."""
    t = s.target
    if t.motion == "waypoints" and not t.waypoints_m:
        raise ScenarioError(
            '[target] motion = "waypoints" needs waypoints_m = [[x, y], ...] (at least one)'
        )
    try:
        path = s.target_path()
    except PathError as exc:
        raise ScenarioError(
            f"[target] waypoints_m cannot be flown: {exc}; move the waypoints or raise "
            f"turn_accel_mps2 = {t.turn_accel_mps2:g}"
        ) from None
    top_hz = s.centre_hz(s.channels.count - 1) + s.channels.bandwidth_hz / 2.0
    v_max = C_MPS / top_hz / (4 * s.radar.pri_s)
    if t.speed_mps >= v_max:
        raise ScenarioError(
            f"[target] speed_mps = {t.speed_mps:g} reaches the unambiguous radial speed "
            f"lambda / (4 PRI) = {v_max:.1f} m/s: its Doppler would fold; lower it or pri_s"
        )
    area = s.network.area_m
    corners = np.array([[0.0, 0.0], [area, 0.0], [0.0, area], [area, area]])
    end_s = s.run.frames * s.frame_s
    if math.isfinite(path.lap_s):  # a loop repeats: its first pass and one lap suffice
        end_s = min(end_s, path.lap_start_s + path.lap_s + s.frame_s)
    times = np.arange(0.0, end_s, s.frame_s) + 0.5 * s.frame_s
    far_m, when_s = path.max_distance_m(corners, times)
    far_m += 0.5 * t.speed_mps * s.radar.dwell_pulses * s.radar.pri_s  # the dwell's ends
    if far_m > s.max_range_m:
        raise ScenarioError(
            f"[target] the path takes the target {far_m / 1e3:.2f} km from a corner of the "
            f"node area at t = {when_s:.1f} s (frame {int(when_s / s.frame_s)}), beyond the "
            f"{s.max_range_m / 1e3:.2f} km a node ranges without ambiguity (PRI "
            f"{s.radar.pri_s:g} s): its echo would fold into a wrong range. Run fewer frames, "
            'keep the target over the area (motion = "waypoints" with loop = true, as in '
            "the loop profile) or raise [radar] pri_s"
        )


def scenario_from_dict(data: dict[str, Any], name: str = "custom") -> Scenario:
    """Build and validate a scenario from a parsed TOML (or recorded JSON) mapping."""
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario is a table of sections, not {type(data).__name__}")
    data = dict(data)
    name = data.pop("name", name)
    if not isinstance(name, str) or len(name) > MAX_NAME_CHARS:
        raise ScenarioError(f"name must be a string of at most {MAX_NAME_CHARS} characters")
    kwargs: dict[str, Any] = {}
    for sec, values in data.items():
        cls = SECTIONS.get(sec)
        if cls is None:
            raise ScenarioError(
                f"unknown section [{sec}]: allowed sections are {', '.join(SECTIONS)}"
            )
        if not isinstance(values, dict):
            raise ScenarioError(f"[{sec}] must be a table of key = value pairs")
        defs = {f.name: f for f in fields(cls)}
        checked = {}
        for key, value in values.items():
            if key not in defs:
                raise ScenarioError(
                    f"unknown key [{sec}] {key}: allowed keys are {', '.join(defs)}"
                )
            checked[key] = _check_value(sec, key, defs[key], value)
        kwargs[sec] = cls(**checked)
    scenario = Scenario(name=name, **kwargs)
    _cross_checks(scenario)
    return scenario
