"""A run's set-up, built once: every actor of one trial, made the same way wherever it runs.

``RunSetup.build`` takes (scenario, policy id, seed, parameters, geometry) and derives
what every actor knows before frame 0; ``emulator()``, ``node(m)`` and ``coordinator()``
make the actors with their policy halves on their own generators. The in-process engine
makes all of them; each process of a distributed run makes its own from the same inputs,
so both run the same actors on the same draws.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from crn_hil.policies import make_halves, resolve_params
from crn_hil.policies.base import CoordinatorHalf, NodeHalf, PolicySetup
from crn_hil.rf.emulator import Emulator, FrameCache
from crn_hil.rf.footprint import Footprint
from crn_hil.rf.geometry import Geometry, make_geometry
from crn_hil.rf.interference import InterferenceSource, SynthesizedInterference
from crn_hil.run.coordinator import Coordinator
from crn_hil.run.emulator import EmulatorActor
from crn_hil.run.node import Node
from crn_hil.scenario import Scenario
from crn_hil.seeding import keyed_rng, purpose_id
from crn_hil.tracking.local import LocalTrack


def _policy_halves(
    policy_id: str, setup: PolicySetup
) -> tuple[CoordinatorHalf, Callable[[], NodeHalf]]:
    """A fresh CC half and the node-half factory: the run's one call into the registry."""
    return make_halves(policy_id, setup)


def policy_setup(
    scenario: Scenario, geometry: Geometry, seed: int, policy_id: str, params: dict[str, Any]
) -> PolicySetup:
    """What both policy halves know before frame 0: public network facts and a prior cue."""
    r, t = scenario.radar, scenario.tracker
    cue = keyed_rng(seed, "prior-cue").standard_normal(4)
    sigma = np.array([t.prior_position_sigma_m] * 2 + [t.prior_velocity_sigma_mps] * 2)
    prior = np.concatenate([geometry.target_start_m, geometry.target_velocity_mps]) + cue * sigma
    coef = (
        10 ** (r.tx_power_dbw / 10)
        * 10 ** (2 * r.gain_db / 10)
        * scenario.target.rcs_m2
        / (4 * math.pi) ** 3
    )
    return PolicySetup(
        nodes=scenario.network.nodes,
        channels=scenario.channels.count,
        frames=scenario.run.frames,
        node_positions_m=geometry.nodes_m,
        wavelengths_m=np.array([scenario.wavelength_m(n) for n in range(scenario.channels.count)]),
        echo_power_coef=coef,
        frame_s=scenario.frame_s,
        prior_state=prior,
        prior_sigma=sigma,
        process_noise=t.process_noise,
        shared_seed=int(keyed_rng(seed, "shared-seed", purpose_id(policy_id)).integers(2**62)),
        params=params,
    )


@dataclass(frozen=True, eq=False)
class RunSetup:
    """One trial of one policy: its inputs and the makers of its actors."""

    scenario: Scenario
    policy_id: str
    seed: int
    params: dict[str, Any]  # resolved: the policy's defaults overlaid with the given ones
    geometry: Geometry
    policy: PolicySetup
    needs_truth: bool  # the CC half is handed the truth one frame ahead (the oracle)

    @classmethod
    def build(
        cls,
        scenario: Scenario,
        policy_id: str,
        seed: int,
        params: dict[str, Any] | None = None,
        geometry: Geometry | None = None,
    ) -> RunSetup:
        """``geometry`` (default: drawn from ``seed``) lets a replay keep the recorded node
        positions and target path while ``seed`` changes the noise and the policies' draws."""
        params = resolve_params(policy_id, params)
        if geometry is None:
            geometry = make_geometry(scenario, seed)
        policy = policy_setup(scenario, geometry, seed, policy_id, params)
        needs_truth = bool(_policy_halves(policy_id, policy)[0].needs_truth)
        return cls(scenario, policy_id, seed, params, geometry, policy, needs_truth)

    @property
    def frames(self) -> int:
        return self.scenario.run.frames

    def emulator(
        self, source: InterferenceSource | None = None, draws: FrameCache | None = None
    ) -> EmulatorActor:
        """``source``: the interference (default synthesised from the seed; a replay passes
        the recorded tape); ``draws``: the receiver draws shared with other runs of this
        scenario, seed and source (default the emulator's own)."""
        if source is None:
            source = SynthesizedInterference(self.scenario, self.seed, self.geometry)
        rf = Emulator(self.scenario, self.seed, self.geometry, source, draws)
        return EmulatorActor(rf, self.policy_id, self.needs_truth)

    def node(self, m: int) -> Node:
        """Node ``m`` with its policy half reset on its own generator and its own track
        started from the public prior cue."""
        half = _policy_halves(self.policy_id, self.policy)[1]()
        half.reset(self.policy, m, keyed_rng(self.seed, f"policy-node:{self.policy_id}", m))
        footprint = Footprint.of(self.scenario)
        track = LocalTrack(self.policy.new_tracker(), m, footprint, self.policy.prior_sigma)
        return Node(self.scenario, m, half, track)

    def nodes(self) -> list[Node]:
        return [self.node(m) for m in range(self.scenario.network.nodes)]

    def coordinator(self) -> Coordinator:
        """The CC with a fresh policy half; its generator is handed over at ``start``."""
        half = _policy_halves(self.policy_id, self.policy)[0]
        rng = keyed_rng(self.seed, f"policy-cc:{self.policy_id}")
        return Coordinator(self.policy, half, rng)
