"""Per-frame and per-run diagnostics: detections, track loss, NEES and its consistency, the
commit frame, convergence at 5 % and 1 dB; the summary carries every key docs/summary.md
documents; the recorded metrics round-trip; a long run is finite and warning-free."""

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from crn_hil.io.log import codec
from crn_hil.io.log.codec import FrameMetrics
from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.policies.base import commit_notices
from crn_hil.rf.emulator import FrameTruth
from crn_hil.run.convergence import TOLERANCE_1DB, convergence_frame
from crn_hil.run.metrics import (
    CHI2_99_4DOF,
    TrialResult,
    frame_metrics,
    gate_half_width_m,
    nees,
    run_level,
)
from crn_hil.run.summary import build_summary
from crn_hil.scenario_files import load_scenario

SUMMARY_DOC = Path(__file__).resolve().parents[1] / "docs" / "summary.md"


def _truth(target=(100.0, 200.0), velocity=(10.0, 0.0)) -> FrameTruth:
    return FrameTruth(
        frame=0,
        target_m=np.array(target),
        target_velocity_mps=np.array(velocity),
        ranges_m=np.array([1000.0, 2000.0]),
        sinr=np.array([[4.0, 1.0, 2.0], [3.0, 1.0, 0.5]]),
        chosen_sinr=np.array([4.0, 1.0]),
        collided=np.array([False, False]),
        beam_gain=np.ones(2),
    )


def _state(position=(100.0, 200.0), velocity=(10.0, 0.0), cov=None) -> TrackState:
    cov = np.diag([4.0, 9.0, 1.0, 0.25]) if cov is None else cov
    return TrackState(0, position, velocity, tuple(np.ravel(cov)), 2)


def _est(node: int, detected: bool) -> NodeEstimate:
    return NodeEstimate(
        frame=0, node=node, channel=node, detected=detected, collided=False,
        range_m=1001.0 if detected else None, radial_velocity_mps=None, sin_angle=None,
        sinr_db=3.0 if detected else None, post_sinr_db=None, range_sigma_m=None,
        velocity_sigma_mps=None, sin_angle_sigma=None, noise_power_w=1e-12,
        sensed_power_w=(1e-12,) * 3,
    )  # fmt: skip


def test_nees_is_the_mahalanobis_error_and_none_when_not_positive_definite():
    state = _state(position=(102.0, 197.0), velocity=(11.0, 0.5))
    assert nees(state, _truth()) == pytest.approx(4 / 4 + 9 / 9 + 1 / 1 + 0.25 / 0.25)
    rot = np.array([[1.0, 0.9, 0, 0], [0.9, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
    e = np.array([2.0, -3.0, 1.0, 0.5])
    got = nees(_state((102.0, 197.0), (11.0, 0.5), rot), _truth())
    assert got == pytest.approx(float(e @ np.linalg.solve(rot, e)))
    assert nees(_state(cov=np.zeros((4, 4))), _truth()) is None
    assert nees(_state(cov=np.diag([1.0, 1.0, 1.0, -1.0])), _truth()) is None
    assert nees(_state(cov=np.diag([1.0, 1.0, 1.0, math.nan])), _truth()) is None
    assert nees(_state(position=(math.inf, 0.0)), _truth()) is None


def test_frame_metrics_diagnostics():
    scen = load_scenario("paper")
    half = gate_half_width_m(scen)
    assert half == pytest.approx((64 - 20) / 2 * scen.range_bin_m)  # gate minus pulse
    ests = [_est(0, True), _est(1, False)]
    inbox = [Feedback(1, 0, "etc-list", (2.0,))] + commit_notices(1, 2)
    m = frame_metrics(scen, _truth(), ests, _state(), inbox, [0, 1])
    assert m["detected"] == [True, False] and m["detecting_nodes"] == 1
    assert m["nodes_lost"] == [False, False]
    assert m["commit"] is True and m["track_lost"] is False
    assert m["feedback_values"] == 1  # the etc-list's value; commit notices are not counted
    assert m["nees"] == pytest.approx(0.0)
    far = _state(position=(100.0 + half + 1.0, 200.0))
    m = frame_metrics(scen, _truth(), ests, far, [], [0, 1])
    assert m["track_lost"] is True and m["commit"] is False
    assert m["feedback_values"] == 0 and m["channels"] == [0, 1]
    searching = [ests[0], dataclasses.replace(ests[1], dwell_mode="search")]
    m = frame_metrics(scen, _truth(), searching, _state(), [], [0, 1])
    assert m["nodes_lost"] == [False, True] and m["track_lost"] is True


def _per_frame(commit_at=None, frames=300, good_from=0, nees_value=1.0):
    u_star = np.full(frames, 10.0)
    u = np.where(np.arange(frames) >= good_from, 10.0, 5.0)
    return {
        "utility": list(u),
        "optimal_utility": list(u_star),
        "regret": list(u_star - u),
        "nees": [nees_value] * (frames - 10) + [None] * 5 + [CHI2_99_4DOF + 1] * 5,
        "commit": None if commit_at is None else [k == commit_at for k in range(frames)],
        "track_lost": [k < 3 for k in range(frames)],
    }


def test_run_level_values():
    pf = _per_frame(commit_at=40, good_from=60)
    out = run_level(pf)
    assert out["commit_frame"] == 40 and out["convergence_frame"] == 60
    assert out["regret_fraction_after_commit"] == pytest.approx(20 * 5 / (260 * 10))
    assert out["nees_above_chi2_99"] == pytest.approx(5 / 295)
    assert out["track_lost_frames"] == 3
    none = _per_frame()
    del none["commit"], none["track_lost"]
    out = run_level(none | {"nees": [None] * 300})
    assert out["commit_frame"] is None and out["regret_fraction_after_commit"] is None
    assert out["nees_above_chi2_99"] is None and out["track_lost_frames"] is None


def test_convergence_within_one_db_is_looser_than_five_percent():
    opt = np.ones(300)
    u = np.full(300, 0.85)  # 0.7 dB below: inside 1 dB, outside 5 %
    assert convergence_frame(u, opt) is None
    assert convergence_frame(u, opt, tolerance=TOLERANCE_1DB) == 0
    assert 10 * math.log10(1 - TOLERANCE_1DB) == pytest.approx(-1.0)


def _documented_run_keys() -> set[str]:
    text = SUMMARY_DOC.read_text()
    table = text[text.index("Per run (K = frames") :]
    table = table[table.index("| key |") :] + "\n\n"  # the table may end the file
    keys = set()
    for row in table[: table.index("\n\n")].splitlines()[2:]:
        keys |= set(re.findall(r"`([a-z0-9_]+)`", row.split("|")[1]))
    return keys


def test_summary_has_every_documented_run_key_and_no_other(quick):
    from crn_hil.run.engine import run_trial

    r = run_trial(quick.with_frames(30), "c-etc", seed=0)
    entry = build_summary(quick, 0, [r])["runs"][0]
    assert set(entry) == _documented_run_keys()
    assert len(entry["detected"]) == 30 and len(entry["detected"][0]) == quick.network.nodes
    assert entry["detecting_nodes"] == [sum(d) for d in entry["detected"]]


def test_recorded_metrics_round_trip_with_the_diagnostics():
    values = {
        "utility": 1.0, "optimal_utility": 2.0, "regret": 1.0, "feedback_values": 5,
        "collisions": 0, "position_error_m": 0.5, "optimal": (0, 1), "channels": [1, 0],
        "sinr_true_db": [1.0, 2.0], "sinr_est_db": [None, 2.1], "range_error_m": [None, 0.1],
        "detected": [False, True], "detecting_nodes": 1, "nodes_lost": [False, False],
        "nees": None, "track_lost": True, "commit": False,
    }  # fmt: skip
    for vals in (values, values | {"nees": 3.5}):
        back = codec.decode("crn_hil.FrameMetrics", codec.encode(FrameMetrics(7, vals)))
        assert back.values == vals
    old = {k: v for k, v in values.items() if k not in ("detected", "detecting_nodes",
           "nodes_lost", "nees", "track_lost", "commit")}  # fmt: skip
    assert codec.decode("crn_hil.FrameMetrics", codec.encode(FrameMetrics(7, old))).values == old


def test_trial_result_finish_gives_the_run_level_values():
    r = TrialResult("c-etc", 0, 0, {})
    pf = _per_frame(commit_at=12)
    for k in range(300):
        r.append({key: v[k] for key, v in pf.items()})
    r.finish()
    assert r.extras["commit_frame"] == 12 and r.extras["track_lost_frames"] == 3


@pytest.mark.slow
def test_a_long_run_is_finite_and_warning_free():
    """The loop profile for one lap and a half (2400 frames) with the exploration and
    Musical Chairs; pytest turns any warning into an error."""
    from crn_hil.run.engine import run_trial

    loop = load_scenario("loop").with_frames(2400)
    for pid in ("c-etc", "mc"):
        r = run_trial(loop, pid, seed=2, params={"t0": 300} if pid == "mc" else None)
        entry = build_summary(loop, 2, [r])["runs"][0]
        assert all(x is None or math.isfinite(x) for x in entry["nees"])
        assert all(math.isfinite(x) for x in entry["regret"] + entry["position_error_m"])
