"""A radar node actor: its policy half picks the channel, its own track aims the gate and
the beam, its processor makes the estimate."""

from __future__ import annotations

from collections.abc import Sequence

from crn_hil.dsp.node_processing import NodeProcessor
from crn_hil.messages import Feedback, IQBlock, NodeCommand, NodeEstimate
from crn_hil.policies.base import NodeHalf
from crn_hil.scenario import Scenario
from crn_hil.tracking.local import LocalTrack


class Node:
    """``command`` then ``process``: the node's whole frame, from its inputs only.

    What the node knows of the target is its own track (``track``, fed with its own
    estimates) and what its policy half takes from the CC's feedback; the half gets the
    track to read before frame 0."""

    def __init__(self, scenario: Scenario, node: int, policy: NodeHalf, track: LocalTrack):
        self.id = node
        self.processor = NodeProcessor(scenario)
        self.policy = policy
        self.track = track
        policy.attach(track)

    def command(self, frame: int, inbox: Sequence[Feedback]) -> NodeCommand:
        """The channel (the policy's, from ``inbox``), the gate and the beam for ``frame``."""
        channel = int(self.policy.select(frame, inbox))
        aim = self.track.aim(frame, self.policy.target_cue(frame))
        return NodeCommand(frame, self.id, channel, aim.gate_start, aim.pointing_rad)

    def process(self, block: IQBlock) -> NodeEstimate:
        return process_all([self], [block])[0]


def process_all(nodes: Sequence[Node], blocks: Sequence[IQBlock]) -> list[NodeEstimate]:
    """``node.process(block)`` for every pair, with the signal processing batched over the
    nodes (bit-identical to one at a time; see ``NodeProcessor.process_many``)."""
    if not nodes:
        return []
    return take_estimates(nodes, nodes[0].processor.process_many(blocks))


def take_estimates(nodes: Sequence[Node], measured: Sequence[NodeEstimate]) -> list[NodeEstimate]:
    """Hand each node its measured estimate: it goes to the node's own track (which adds
    its state to it), then to its policy half; returns what the nodes report."""
    estimates = []
    for node, estimate in zip(nodes, measured, strict=True):
        estimate = node.track.observe(estimate)
        node.policy.update(estimate)
        estimates.append(estimate)
    return estimates
