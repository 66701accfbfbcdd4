"""Messages that cross between actors: frozen dataclasses with an explicit frame index.

Times are integer nanoseconds of the scenario clock (frame k starts at k * frame_s).
Byte encodings live in one codec module (``crn_hil.io.log.codec``), not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class IQBlock:
    """What node ``node`` received in frame ``frame`` on its chosen channel (ci16), with the
    gate and beam it commanded.

    ``cube``: int16 (2 subarrays, P pulses, G gate samples, I/Q), starting at fast-time
    sample ``gate_start`` of each PRI, received on the beam steered to ``pointing_rad`` (rad,
    counter-clockwise from +x); ``listen``: int16 (N channels, S samples, I/Q), the
    passive-listening snippet of every channel.
    """

    frame: int
    node: int
    channel: int
    gate_start: int
    pointing_rad: float
    cube: np.ndarray
    cube_scale: float
    listen: np.ndarray
    listen_scale: float


@dataclass(frozen=True)
class NodeCommand:
    """What node ``node`` asks of its front end for frame ``frame``: the channel to transmit
    in, the first fast-time sample of its range gate in each PRI and its beam's azimuth
    (rad, counter-clockwise from +x). Its policy decides the channel, the node's own track
    (or what its policy gives it) the gate and the beam."""

    frame: int
    node: int
    channel: int
    gate_start: int
    pointing_rad: float


#: how a node aimed its gate and beam in a frame (``NodeEstimate.dwell_mode``)
DWELL_MODES = ("track", "search", "cue")


@dataclass(frozen=True)
class NodeEstimate:
    """One node's measurement of frame ``frame`` (at mid-frame), from its IQ block only,
    with the gate and beam it measured with and the state of its own track.

    ``sin_angle`` is the sine of the bearing off ``pointing_rad``. ``dwell_mode``: where the
    gate and beam came from — ``track`` (the node's own track), ``search`` (its search
    pattern, after it lost the target) or ``cue`` (a target fix its policy gave it);
    ``track_losses`` and ``acquisitions`` count, up to and including this frame, how often
    its own track was lost and how often a search found the target again. The defaults
    (``dwell_mode`` empty) serve a stand-in for a node that sent nothing."""

    frame: int
    node: int
    channel: int
    detected: bool
    collided: bool
    range_m: float | None
    radial_velocity_mps: float | None
    sin_angle: float | None
    sinr_db: float | None
    post_sinr_db: float | None
    range_sigma_m: float | None
    velocity_sigma_mps: float | None
    sin_angle_sigma: float | None
    noise_power_w: float
    sensed_power_w: tuple[float, ...]
    gate_start: int = 0
    pointing_rad: float = 0.0
    dwell_mode: str = ""
    track_losses: int = 0
    acquisitions: int = 0


@dataclass(frozen=True)
class TrackState:
    """The CC's fused target state after frame ``frame`` (at its mid-frame), how many
    node estimates it fused, and whether the CC restarted its lost track in this frame
    (``reinitiated``, crn_hil.tracking.initiation)."""

    frame: int
    position_m: tuple[float, float]
    velocity_mps: tuple[float, float]
    covariance: tuple[float, ...]
    detections: int
    reinitiated: bool = False


@dataclass(frozen=True)
class Feedback:
    """CC -> node message, used by the node when it selects a channel in frame ``frame``.

    ``counted`` says whether its values count towards F_a (values sent for channel selection).
    """

    frame: int
    node: int
    kind: str
    values: tuple[float, ...]
    counted: bool = True

    @property
    def value_count(self) -> int:
        return len(self.values)
