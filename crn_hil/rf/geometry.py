"""Ground truth: node positions and the target's path (the emulator's)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from crn_hil.scenario import Scenario
from crn_hil.seeding import keyed_rng
from crn_hil.trajectory import TargetPath


@dataclass(frozen=True, eq=False)
class Geometry:
    """Node positions (M, 2) in m, array boresights (M,) in rad, and the target's path.

    The path is ``target_start_m`` and ``target_velocity_mps`` (the velocity at t = 0: the
    constant velocity, or the speed along a waypoint path's first leg), plus for
    ``motion = "waypoints"`` the waypoints (W, 2), the turns' lateral acceleration and
    whether the path loops: everything needed to rebuild it (``crn_hil.trajectory``).
    ``boresight_rad`` is each array's rest direction (towards the area centre), recorded with
    the geometry; the beam itself is steered electronically to the pointing it is given in
    each frame.
    """

    nodes_m: np.ndarray
    boresight_rad: np.ndarray
    target_start_m: np.ndarray
    target_velocity_mps: np.ndarray
    motion: str = "constant-velocity"
    waypoints_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    turn_accel_mps2: float = 0.0
    loop: bool = False

    @cached_property
    def path(self) -> TargetPath:
        if self.motion == "constant-velocity":
            return TargetPath(self.target_start_m, self.target_velocity_mps)
        return TargetPath(
            self.target_start_m,
            self.target_velocity_mps,
            self.waypoints_m,
            self.turn_accel_mps2,
            self.loop,
        )

    def target_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """Target position at time(s) ``t_s``: shape (2,) or (len(t), 2)."""
        return self.path.position(t_s)

    def velocity_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """Target velocity at time(s) ``t_s``: shape (2,) or (len(t), 2)."""
        return self.path.velocity(t_s)

    def ranges_m(self, t_s: float | np.ndarray) -> np.ndarray:
        """Range from every node to the target: (M,) or (len(t), M)."""
        return self.ranges_to(self.target_at(t_s))

    def ranges_to(self, position_m: np.ndarray) -> np.ndarray:
        """Range from every node to ``position_m`` (2,) or (K, 2): (M,) or (K, M)."""
        return np.linalg.norm(position_m[..., None, :] - self.nodes_m, axis=-1)

    def bearings_rad(self, position_m: np.ndarray) -> np.ndarray:
        """(M,) bearing from every node to ``position_m`` (2,), counter-clockwise from +x."""
        d = np.asarray(position_m, dtype=float) - self.nodes_m
        return np.arctan2(d[:, 1], d[:, 0])


def make_geometry(scenario: Scenario, seed: int) -> Geometry:
    """Nodes uniform in the area, drawn from the trial seed; boresight towards the area centre."""
    net = scenario.network
    rng = keyed_rng(seed, "node-positions")
    nodes = rng.uniform(0.0, net.area_m, size=(net.nodes, 2))
    centre = np.array([net.area_m / 2, net.area_m / 2])
    d = centre - nodes
    boresight = np.arctan2(d[:, 1], d[:, 0])
    tgt = scenario.target
    path = scenario.target_path()
    waypoints = tgt.motion == "waypoints"
    return Geometry(
        nodes_m=nodes,
        boresight_rad=boresight,
        target_start_m=path.start_m,
        target_velocity_mps=path.velocity(0.0),  # along the first leg on a waypoint path
        motion=tgt.motion,
        waypoints_m=np.array(tgt.waypoints_m, dtype=float).reshape(-1, 2),
        turn_accel_mps2=tgt.turn_accel_mps2 if waypoints else 0.0,
        loop=tgt.loop if waypoints else False,
    )


def frame_mid_s(scenario: Scenario, frame: int) -> float:
    """Mid-frame time of ``frame``: the epoch of every estimate and the error truth."""
    return (frame + 0.5) * scenario.frame_s
