"""Every registered policy: deterministic, valid channels, halves talk only via messages,
feedback counted as the policy table (docs/policies.md) says; plus orderings that hold
robustly on a small run."""

import copy
import dataclasses
import json

import numpy as np
import pytest

import crn_hil.run.setup as run_setup
from crn_hil.messages import Feedback
from crn_hil.policies import get_spec, make_halves, policy_ids, resolve_params
from crn_hil.policies.base import CoordinatorHalf, NodeHalf
from crn_hil.policies.etc_exploration import LIST_KIND, block_frames, eliminate
from crn_hil.policies.target_fix import POSITION_KIND
from crn_hil.run.engine import run_trial

LEARNING = ["c-etc", "c-etp", "h-etp", "etp", "mc"]


@pytest.fixture(scope="module")
def small(quick):
    return quick.with_frames(70)


class Inbox:
    """Observer keeping every delivered message."""

    def __init__(self):
        self.msgs: list[Feedback] = []

    def on_frame(self, rec):
        self.msgs += rec.inbox


def test_learning_policies_are_registered_with_documented_defaults():
    for pid in LEARNING:
        spec = get_spec(pid)
        assert spec.defaults, pid
        assert set(spec.docs) == set(spec.defaults), pid
    assert resolve_params("h-etp", {"feedback_period": "5"})["feedback_period"] == 5


@pytest.mark.parametrize("pid", policy_ids())
def test_deterministic_and_valid(small, pid):
    a = run_trial(small, pid, seed=4).per_frame
    b = run_trial(small, pid, seed=4).per_frame
    assert a["channels"] == b["channels"]
    assert a["feedback_values"] == b["feedback_values"]
    ch = np.array(a["channels"])
    assert ch.shape == (small.run.frames, small.network.nodes)
    assert ch.min() >= 0 and ch.max() < small.channels.count
    assert np.issubdtype(ch.dtype, np.integer)


def _wire(msg: Feedback) -> Feedback:
    """A message as it would arrive from another process: JSON and back."""
    d = json.loads(json.dumps(dataclasses.asdict(msg)))
    return Feedback(**(d | {"values": tuple(d["values"])}))


class IsolatedNode(NodeHalf):
    """Wraps a node half: its own copy of the setup, inbox round-tripped through JSON."""

    def __init__(self, inner: NodeHalf):
        self.inner = inner

    def reset(self, setup, node, rng):
        self.inner.reset(copy.deepcopy(setup), node, rng)

    def select(self, frame, inbox):
        inbox = [dataclasses.replace(_wire(m)) for m in inbox]
        return self.inner.select(frame, inbox)

    def update(self, estimate):
        self.inner.update(dataclasses.replace(estimate))

    def attach(self, track):
        self.inner.attach(track)

    def target_cue(self, frame):
        return self.inner.target_cue(frame)


def _references(obj, target, depth=4, seen=None) -> bool:
    seen = seen if seen is not None else set()
    if obj is target:
        return True
    if depth == 0 or id(obj) in seen or isinstance(obj, str | bytes | int | float):
        return False
    seen.add(id(obj))
    if isinstance(obj, dict):
        items = list(obj.values())
    elif isinstance(obj, list | tuple | set):
        items = list(obj)
    elif hasattr(obj, "__dict__"):
        items = list(vars(obj).values())
    else:
        return False
    return any(_references(v, target, depth - 1, seen) for v in items)


@pytest.mark.parametrize("pid", policy_ids())
def test_halves_talk_only_through_messages(small, pid, monkeypatch):
    plain = run_trial(small, pid, seed=2).per_frame
    made = {"cc": [], "nodes": []}

    def isolated(policy_id, setup):
        cc, factory = make_halves(policy_id, setup)
        made["cc"].append(cc)

        def node_factory():  # built with no reference to a coordinator half
            half = IsolatedNode(factory())
            made["nodes"].append(half)
            return half

        return cc, node_factory

    monkeypatch.setattr(run_setup, "_policy_halves", isolated)
    wired = run_trial(small, pid, seed=2).per_frame
    assert wired["channels"] == plain["channels"]
    assert wired["feedback_values"] == plain["feedback_values"]
    assert len(made["nodes"]) == small.network.nodes and made["cc"]
    for half in made["nodes"]:
        assert not any(_references(half, cc) for cc in made["cc"])


FAST = {"max_epochs": 2}  # commit after epoch 2 (frame 3 N), so the tail is long


class PoisonedCoordinator(CoordinatorHalf):
    """Wraps a CC half: every node also finds, first in its inbox every frame, a target fix
    (position and velocity) kilometres from the target, sent uncounted."""

    def __init__(self, inner: CoordinatorHalf):
        self.inner, self.needs_truth = inner, inner.needs_truth

    def _poison(self, frame: int) -> list[Feedback]:
        fix = (-4000.0, 25000.0, 150.0, -150.0)
        return [Feedback(frame, m, POSITION_KIND, fix, counted=False) for m in range(self.nodes)]

    def reset(self, setup, rng):
        self.nodes = setup.nodes
        return self._poison(0) + self.inner.reset(setup, rng)

    def update(self, frame, estimates, state, truth_next=None):
        return self._poison(frame + 1) + self.inner.update(frame, estimates, state, truth_next)


class Commands:
    def __init__(self):
        self.commands = []

    def on_frame(self, rec):
        self.commands.append(rec.commands)


@pytest.mark.parametrize("pid", policy_ids())
def test_a_poisoned_target_fix_moves_only_a_policy_that_may_use_it(small, pid, monkeypatch):
    """Channel, gate and beam of every node in every frame are unchanged by a false target
    state the nodes may not use (every policy but H-ETP, whose position feedback is counted;
    C-ETP uses a fix only with send_position); H-ETP's nodes follow it."""
    params = FAST if "max_epochs" in get_spec(pid).defaults else None

    def commands():
        obs = Commands()
        run_trial(small, pid, seed=3, params=params, observer=obs)
        return obs.commands

    clean = commands()

    def poisoned(policy_id, setup):
        cc, factory = make_halves(policy_id, setup)
        return PoisonedCoordinator(cc), factory

    monkeypatch.setattr(run_setup, "_policy_halves", poisoned)
    if pid == "h-etp":
        assert commands() != clean
    else:
        assert commands() == clean


def _run_with_inbox(scenario, pid, seed, params=None):
    params = FAST | (params or {})
    obs = Inbox()
    pf = run_trial(scenario, pid, seed=seed, params=params, observer=obs).per_frame
    return pf, obs.msgs


def _commit_frame(msgs):
    return next(m.frame for m in msgs if m.kind == LIST_KIND and m.value_count == 1)


def test_exploration_lists_are_counted_per_listed_matching(small):
    pf, msgs = _run_with_inbox(small, "c-etc", 1)
    lists = [m for m in msgs if m.kind == LIST_KIND]
    assert lists and all(m.counted for m in lists)
    commit = _commit_frame(msgs)
    m_count = small.network.nodes
    per_frame = np.array(pf["feedback_values"])
    assert per_frame[commit:].sum() == m_count  # the commit list itself, then nothing
    assert per_frame.sum() == sum(m.value_count for m in lists)
    # the first list (cyclic shifts) is the initial condition, not sent
    assert (
        per_frame[: small.channels.count * block_frames(get_spec("c-etc").defaults, 1)].sum() == 0
    )


def test_c_etp_sends_the_whole_matrix_every_frame_after_commit(small):
    pf, msgs = _run_with_inbox(small, "c-etp", 1)
    commit = _commit_frame(msgs)
    m, n = small.network.nodes, small.channels.count
    fb = np.array(pf["feedback_values"])
    assert commit < small.run.frames - 5
    assert np.all(fb[commit + 1 :] == m * m * n)  # M*N values to each of M nodes
    assert fb[commit] == m * m * n + m  # plus the one-matching list


@pytest.mark.parametrize(("period", "velocity"), [(1, 0), (5, 0), (5, 1)])
def test_h_etp_sends_metric_once_then_position(small, period, velocity):
    params = {"feedback_period": period, "send_velocity": velocity}
    pf, msgs = _run_with_inbox(small, "h-etp", 1, params)
    commit = _commit_frame(msgs)
    m, n = small.network.nodes, small.channels.count
    fb = np.array(pf["feedback_values"])
    per_pos = 4 if velocity else 2  # position (+ velocity to extrapolate)
    assert fb[commit] == m * (1 + n + per_pos)  # list + channel metric + position
    after = fb[commit + 1 :]
    expect = [m * per_pos if (j + 1) % period == 0 else 0 for j in range(after.size)]
    assert after.tolist() == expect
    assert sum(1 for x in msgs if x.kind == "channel-metric") == m


def test_etp_and_mc_send_nothing_after_setup(small):
    pf, msgs = _run_with_inbox(small, "etp", 1)
    commit = _commit_frame(msgs)
    fb = np.array(pf["feedback_values"])
    assert fb[commit] == small.network.nodes * (1 + small.channels.count)
    assert fb[commit + 1 :].sum() == 0
    obs = Inbox()
    pf = run_trial(small, "mc", seed=1, observer=obs).per_frame
    assert obs.msgs == [] and sum(pf["feedback_values"]) == 0


def test_elimination_keeps_the_best_and_drops_clear_losers():
    mean = np.array([[10.0, 1.0, 1.0], [1.0, 5.0, 1.0]])
    width = np.full_like(mean, 0.1)
    alive, nxt, star = eliminate(mean, width, np.ones_like(mean, dtype=bool))
    assert star == (0, 1) and nxt == [(0, 1)]
    wide = np.full_like(mean, 50.0)
    alive, nxt, star = eliminate(mean, wide, np.ones_like(mean, dtype=bool))
    assert alive.all() and len(nxt) > 1 and star in nxt


def test_learning_beats_random_and_feedback_ordering(quick):
    scenario = quick.with_frames(120)
    cum, fa = {}, {}
    for pid in ["random", "c-etc", "c-etp", "h-etp", "etp", "mc"]:
        cum[pid], fa[pid] = [], []
        for seed in (0, 1):
            pf = run_trial(scenario, pid, seed=seed).per_frame
            cum[pid].append(sum(pf["regret"]))
            fa[pid].append(sum(pf["feedback_values"]) / (scenario.network.nodes * 120))
    for pid in ["c-etc", "c-etp", "h-etp"]:
        assert np.mean(cum[pid]) < np.mean(cum["random"]), (pid, cum)
    mean = {k: float(np.mean(v)) for k, v in fa.items()}
    assert mean["c-etp"] > mean["h-etp"] > mean["c-etc"] > 0
    assert mean["etp"] < mean["h-etp"]
    assert mean["mc"] == 0 and mean["random"] == 0


def test_mc_explores_then_sits_down(quick):
    scenario = quick.with_frames(120)
    for seed in (0, 1):
        pf = run_trial(scenario, "mc", seed=seed, params={"t0": 60}).per_frame
        ch = np.array(pf["channels"])
        for m in range(scenario.network.nodes):
            assert len(set(ch[:60, m])) >= 3  # uniform random phase
        assert np.all(ch[-20:] == ch[-1])  # then every node stays on one channel


@pytest.mark.parametrize(
    "policy, key, value",
    [
        ("h-etp", "feedback_period", 0),
        ("mc", "epsilon", 0),
        ("c-etc", "epoch_growth", "nan"),
        ("c-etc", "max_epochs", 0),
        ("c-etc", "tolerance", 1.5),
        ("mc", "t0", -1),
    ],
)
def test_out_of_range_parameters_are_policy_errors(policy, key, value):
    from crn_hil.errors import PolicyError
    from crn_hil.policies import resolve_params

    with pytest.raises(PolicyError, match="out of range"):
        resolve_params(policy, {key: value})


def test_tolerance_reaches_the_elimination(monkeypatch):
    """The ``tolerance`` parameter is what the CC's elimination step is called with."""
    import crn_hil.policies.etc_exploration as etc
    from crn_hil.scenario_files import load_scenario

    seen = []
    real = etc.eliminate

    def spy(*args, **kwargs):
        seen.append(kwargs.get("tolerance"))
        return real(*args, **kwargs)

    monkeypatch.setattr(etc, "eliminate", spy)
    run_trial(load_scenario("quick").with_frames(40), "c-etc", seed=1, params={"tolerance": 0.3})
    assert seen and set(seen) == {0.3}


def test_the_oracle_sends_its_truth_uncounted(small):
    """The oracle's nodes get the best channels on the true SINR and the true target
    position of the frame (their cue to re-acquire), none of it counted as feedback."""

    class Truth:
        def __init__(self):
            self.frames = []

        def on_frame(self, rec):
            self.frames.append((rec.inbox, rec.emulated.truth.target_m, rec.channels))

    obs = Truth()
    pf = run_trial(small, "oracle", seed=2, observer=obs).per_frame
    assert sum(pf["feedback_values"]) == 0
    for inbox, target_m, channels in obs.frames:
        assert inbox and not any(m.counted for m in inbox)
        fixes = [m for m in inbox if m.kind == "oracle-target"]
        assert len(fixes) == small.network.nodes
        assert all(m.values == tuple(target_m) for m in fixes)
        picks = {m.node: int(m.values[0]) for m in inbox if m.kind == "oracle-channel"}
        assert tuple(picks[n] for n in range(small.network.nodes)) == channels
