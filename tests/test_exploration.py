"""The ETC family's exploration: what a frame teaches the CC about an edge, statistics that
stay finite, the horizon the commit is judged over, the commit notice, and that on a
spectrum that holds still the exploration commits early to the matching an oracle of the
remaining frames would keep."""

import dataclasses
import math

import numpy as np
import pytest

from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.policies.base import COMMIT_KIND
from crn_hil.policies.etc_exploration import (
    EdgeStats,
    channel_sample,
    confidence_widths,
    horizon_echo_w,
)
from crn_hil.policies.matching import best_matching, utility
from crn_hil.run.engine import run_trial
from crn_hil.run.setup import RunSetup
from crn_hil.scenario_files import load_scenario


@pytest.fixture(scope="module")
def setup():
    return RunSetup.build(load_scenario("paper"), "c-etc", seed=0).policy


def _estimate(detected=False, collided=False, level=1e-12, listened=1e-12, range_m=5000.0,
              sinr_db=None, channel=2) -> NodeEstimate:  # fmt: skip
    return NodeEstimate(
        frame=0, node=1, channel=channel, detected=detected, collided=collided,
        range_m=range_m if detected else None, radial_velocity_mps=0.0 if detected else None,
        sin_angle=0.0 if detected else None, sinr_db=sinr_db, post_sinr_db=None,
        range_sigma_m=None, velocity_sigma_mps=None, sin_angle_sigma=None,
        noise_power_w=level, sensed_power_w=(listened,) * 8,
    )  # fmt: skip


def test_a_miss_teaches_the_level_it_measured_not_zero(setup):
    assert channel_sample(setup, _estimate(level=2e-12, listened=2.2e-12)) == pytest.approx(5e11)


def test_a_detection_teaches_its_sinr_over_the_predicted_echo(setup):
    level = 1e-12
    p_hat = float(setup.predicted_echo_w(np.array([5000.0]))[0, 2])
    sinr_db = 10 * math.log10(2.0 * p_hat / level)  # an echo 3 dB above the radar equation
    got = channel_sample(setup, _estimate(True, level=level, listened=level, sinr_db=sinr_db))
    assert got == pytest.approx(2.0 / level, rel=1e-9)
    # an echo 30 dB off the radar equation is not the target's: the frame counts as a miss
    far = 10 * math.log10(1e3 * p_hat / level)
    assert channel_sample(
        setup, _estimate(True, level=level, listened=level, sinr_db=far)
    ) == pytest.approx(1 / level)


@pytest.mark.parametrize(
    "estimate",
    [
        _estimate(collided=True),  # another node's pulses: nothing about the channel
        _estimate(level=1e-9, listened=1e-12),  # the gate disagrees with listening by 30 dB
        _estimate(level=0.0),
        _estimate(level=math.inf),
        _estimate(level=1e-300, listened=1e-12),
    ],
)
def test_frames_that_say_nothing_about_the_channel_are_skipped(setup, estimate):
    assert channel_sample(setup, estimate) is None


def test_edge_statistics_stay_finite_on_any_samples():
    """No overflow however extreme or long: ratios beyond 1e30 of the first are rejected."""
    stats = EdgeStats(2, 3)
    rng = np.random.default_rng(0)
    for x in rng.lognormal(np.log(1e13), 3.0, 5000):
        stats.add(0, 0, float(x))
    for x in (1e13, 1e300, 1e-300, 5e12, math.inf, math.nan, 0.0, -1.0):
        stats.add(1, 2, x)
    assert stats.rejected == 6 and stats.counts[1, 2] == 2
    mean, var = stats.relative()
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var))
    assert np.all(np.isfinite(stats.means()))
    w = confidence_widths(mean, var, stats.counts, 2.0)
    assert np.all(np.isfinite(w))
    assert w[0, 1] == pytest.approx(np.max(mean))  # never sampled: wide, not eliminated


def test_welford_matches_the_textbook_mean_and_variance():
    stats = EdgeStats(1, 1)
    xs = [3.0, 5.0, 4.0, 8.0]
    for x in xs:
        stats.add(0, 0, x)
    mean, var = stats.relative()
    assert stats.means()[0, 0] == pytest.approx(np.mean(xs))
    assert var[0, 0] * stats.ref**2 == pytest.approx(np.var(xs, ddof=1))


def test_the_horizon_averages_the_echo_along_the_extrapolated_track(setup):
    still = TrackState(0, (4000.0, 3000.0), (0.0, 0.0), (0.0,) * 16, 0)
    r = np.hypot(4000.0 - setup.node_positions_m[:, 0], 3000.0 - setup.node_positions_m[:, 1])
    assert np.allclose(horizon_echo_w(setup, still, 10, 0), setup.predicted_echo_w(r))
    moving = dataclasses.replace(still, velocity_mps=(200.0, 0.0))
    one = horizon_echo_w(setup, moving, 10, 1)  # the next frame only
    x1 = 4000.0 + 200.0 * setup.frame_s
    r1 = np.hypot(x1 - setup.node_positions_m[:, 0], 3000.0 - setup.node_positions_m[:, 1])
    assert np.allclose(one, setup.predicted_echo_w(r1))
    # a horizon past the run's end stops there (one frame is left after frames - 2)
    assert np.allclose(horizon_echo_w(setup, moving, setup.frames - 2, 10**6), one)
    assert np.allclose(
        horizon_echo_w(setup, moving, 10, 0), horizon_echo_w(setup, moving, 10, 10**6)
    )


class Inbox:
    def __init__(self):
        self.msgs: list[Feedback] = []
        self.by_frame: list[list[Feedback]] = []

    def on_frame(self, rec):
        self.msgs += rec.inbox
        self.by_frame.append(list(rec.inbox))


@pytest.mark.parametrize("pid", ["c-etc", "c-etp", "h-etp", "etp"])
def test_the_commit_is_announced_once_per_node_uncounted(quick, pid):
    obs = Inbox()
    run_trial(quick.with_frames(60), pid, seed=1, params={"max_epochs": 2}, observer=obs)
    notices = [m for m in obs.msgs if m.kind == COMMIT_KIND]
    assert sorted(m.node for m in notices) == list(range(quick.network.nodes))
    assert len({m.frame for m in notices}) == 1
    assert all(not m.counted and m.values == () for m in notices)
    commit = notices[0].frame
    assert commit == 3 * quick.channels.count  # epochs 1 and 2 (max_epochs): N, then 2 N frames
    lists = [m for m in obs.by_frame[commit] if m.kind == "etc-list"]
    assert lists and all(m.value_count == 1 for m in lists)  # the same frame as the last list
    frames = [
        k for k, inbox in enumerate(obs.by_frame) if any(m.kind == COMMIT_KIND for m in inbox)
    ]
    assert frames == [commit]


def test_policies_without_exploration_send_no_commit_notice(quick):
    for pid in ("oracle", "mc", "random"):
        obs = Inbox()
        run_trial(quick.with_frames(30), pid, seed=1, observer=obs)
        assert not any(m.kind == COMMIT_KIND for m in obs.msgs), pid


class Truth:
    def __init__(self):
        self.sinr: list[np.ndarray] = []
        self.inbox: list[list[Feedback]] = []

    def on_frame(self, rec):
        self.sinr.append(rec.emulated.truth.sinr.copy())
        self.inbox.append(list(rec.inbox))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 5])
def test_c_etc_commits_early_to_the_best_fixed_matching_on_a_still_spectrum(seed):
    """The paper profile without drift or bursts, 300 frames: C-ETC commits by frame 100
    to a matching within 1 % (of the optimal utility) of the best fixed matching in
    hindsight over the frames that follow, so the learning, not the spectrum, is tested."""
    paper = load_scenario("paper").with_frames(300)
    still = dataclasses.replace(
        paper,
        interference=dataclasses.replace(paper.interference, drift_db=0.0, bursty_channels=0),
    )
    obs = Truth()
    pf = run_trial(still, "c-etc", seed=seed, observer=obs).per_frame
    commit = next(
        k for k, inbox in enumerate(obs.inbox) if any(m.kind == COMMIT_KIND for m in inbox)
    )
    assert commit <= 100
    after = np.array(obs.sinr[commit:])
    opt = sum(utility(x, best_matching(x)) for x in after)
    fixed = best_matching(after.sum(axis=0))
    hindsight = opt - utility(after.sum(axis=0), fixed)
    regret = float(np.sum(pf["regret"][commit:]))
    assert regret <= hindsight + 0.01 * opt
