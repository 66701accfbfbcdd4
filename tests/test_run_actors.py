"""The run's actors (crn_hil.run.setup, coordinator, emulator, metrics): driven one message
at a time, as a bus role drives them, they give what the engine gives."""

import numpy as np
import pytest

import crn_hil.run.setup as run_setup
from crn_hil.errors import PolicyError
from crn_hil.io.bus.protocol import RunContext
from crn_hil.io.log.run_info import make_run_info
from crn_hil.messages import Feedback, NodeCommand
from crn_hil.policies import make_halves, policy_ids
from crn_hil.policies.base import NodeHalf
from crn_hil.run.coordinator import Release
from crn_hil.run.engine import run_trial
from crn_hil.run.metrics import TrialResult, counted_values, frame_metrics
from crn_hil.run.setup import RunSetup


@pytest.fixture(scope="module")
def short(quick):
    return quick.with_frames(25)


def _one_at_a_time(run: RunSetup) -> TrialResult:
    """Every actor stepped on its own (each node's DSP alone, the estimates of the frame
    gathered by node id, as a bus role does): what the CC step returns drives the next frame."""
    emulator, cc = run.emulator(), run.coordinator()
    nodes = {m: run.node(m) for m in reversed(range(run.scenario.network.nodes))}
    release = cc.start(emulator.first_truth())
    result = TrialResult(run.policy_id, 0, run.seed, run.params)
    for k in range(run.frames):
        commands = {m: node.command(k, release.for_node(m)) for m, node in nodes.items()}
        channels = [commands[m].channel for m in sorted(commands)]
        step = emulator.step(k, [commands[m] for m in sorted(commands)])
        by_node = {b.node: nodes[b.node].process(b) for b in reversed(step.output.blocks)}
        estimates = [by_node[m] for m in sorted(by_node)]
        state, nxt = cc.step(k, estimates, step.truth_next)
        inbox = release.inbox
        result.append(
            frame_metrics(run.scenario, step.output.truth, estimates, state, inbox, channels)
        )
        release = nxt
    result.finish()
    return result


@pytest.mark.parametrize("pid", policy_ids())
def test_actors_stepped_one_at_a_time_give_the_engine_result(short, pid):
    engine = run_trial(short, pid, seed=6)
    alone = _one_at_a_time(RunSetup.build(short, pid, 6))
    assert alone.per_frame == engine.per_frame
    assert alone.extras == engine.extras
    assert alone.params == engine.params


def test_the_bus_context_builds_the_engine_setup(short):
    """A bus role's RunSetup (from the run info) matches the engine's: same resolved
    parameters, prior cue, shared seed and truth flag."""
    info = make_run_info(short, 9, "h-etp", {"feedback_period": 3}, mode="distributed")
    bus = RunContext.from_info(info).run
    local = RunSetup.build(short, "h-etp", 9, {"feedback_period": "3"})
    assert bus.params == local.params and bus.params["feedback_period"] == 3
    assert np.array_equal(bus.policy.prior_state, local.policy.prior_state)
    assert bus.policy.shared_seed == local.policy.shared_seed
    assert not bus.needs_truth
    assert RunSetup.build(short, "oracle", 9).needs_truth


def test_release_keeps_its_frame_and_the_send_order():
    fb = [
        Feedback(3, 1, "a", (1.0,)),
        Feedback(4, 0, "b", (2.0,)),  # addressed to another frame: dropped
        Feedback(3, 0, "c", (3.0, 4.0)),
        Feedback(3, 1, "d", (5.0,), counted=False),
    ]
    rel = Release.of(3, fb)
    assert [m.kind for m in rel.inbox] == ["a", "c", "d"]
    assert [m.kind for m in rel.for_node(1)] == ["a", "d"]
    assert counted_values(rel.inbox) == 3


def _commands(frame, channels, gates=(100, 200, 300), pointing=(0.5, -1.0, 2.0)):
    return [
        None if c is None else NodeCommand(frame, m, c, gates[m], pointing[m])
        for m, c in enumerate(channels)
    ]


def test_emulator_holds_a_silent_node_on_its_last_command(short):
    """A node that sends no command keeps its last channel, gate and beam (channel 0, gate
    0 and the array's rest direction before its first)."""
    run = RunSetup.build(short, "random", 2)
    emu = run.emulator()

    def step(k, channels, gates=(100, 200, 300)):
        return emu.step(k, _commands(k, channels, gates)).output.blocks

    first = step(0, [None, 1, 2])
    assert [b.channel for b in first] == [0, 1, 2]
    assert (first[0].gate_start, first[0].pointing_rad) == (0, run.geometry.boresight_rad[0])
    assert [b.channel for b in step(1, [3, None, 4])] == [3, 1, 4]
    held = step(2, [None, None, 2], gates=(7, 8, 9))
    assert [(b.channel, b.gate_start) for b in held] == [(3, 100), (1, 200), (2, 9)]
    assert [b.pointing_rad for b in held] == [0.5, -1.0, 2.0]


def test_a_gate_outside_the_pri_is_refused(short):
    emu = RunSetup.build(short, "random", 2).emulator()
    top = short.pri_samples - short.radar.gate_samples
    with pytest.raises(PolicyError, match=f"node 1 asked for gate start {top + 1}"):
        emu.step(0, _commands(0, [0, 1, 2], gates=(0, top + 1, 5)))


def test_oracle_truth_comes_one_frame_ahead_and_stops_at_the_end(short):
    run = RunSetup.build(short.with_frames(3), "oracle", 2)
    emu = run.emulator()
    first = emu.first_truth()
    steps = [emu.step(k, _commands(k, [0, 1, 2])) for k in range(3)]
    assert first.frame == 0 and np.array_equal(first.sinr, steps[0].output.truth.sinr)
    nxt = steps[0].truth_next
    assert nxt.frame == 1 and np.array_equal(nxt.sinr, steps[1].output.truth.sinr)
    assert np.array_equal(nxt.target_m, steps[1].output.truth.target_m)
    assert steps[2].truth_next is None
    other = RunSetup.build(short, "random", 2).emulator()
    assert other.first_truth() is None


class _OffBand(NodeHalf):
    """Node 0 of a working policy picks a channel past the band in frame 4."""

    def __init__(self, inner: NodeHalf):
        self.inner = inner

    def reset(self, setup, node, rng):
        self.node, self.n = node, setup.channels
        self.inner.reset(setup, node, rng)

    def select(self, frame, inbox):
        chosen = self.inner.select(frame, inbox)
        return self.n if (frame, self.node) == (4, 0) else chosen

    def update(self, estimate):
        self.inner.update(estimate)


def test_a_channel_out_of_range_is_a_policy_error(short, monkeypatch):
    def off_band(policy_id, setup):
        cc, factory = make_halves(policy_id, setup)
        return cc, lambda: _OffBand(factory())

    monkeypatch.setattr(run_setup, "_policy_halves", off_band)
    n = short.channels.count
    with pytest.raises(PolicyError) as err:
        run_trial(short, "random", seed=1)
    assert str(err.value) == (
        f"policy random chose channel {n} for node 0 in frame 4 "
        f"(channels are 0..{n - 1}): a bug in the policy"
    )
