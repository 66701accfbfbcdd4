"""A node's own track (crn_hil.tracking.local): aim, loss, search, acquisition, cue."""

import math
from dataclasses import fields
from dataclasses import replace as dataclasses_replace

import numpy as np
import pytest

from crn_hil.messages import NodeEstimate
from crn_hil.rf.footprint import Footprint
from crn_hil.tracking import local
from crn_hil.tracking.local import LocalTrack, TargetCue, raster
from crn_hil.tracking.tracker import Tracker

NODES = np.array([[0.0, 0.0], [9000.0, 9000.0]])
TARGET = np.array([5000.0, 1000.0, 0.0, 100.0])  # flying north
FRAME_S = 0.0524288
PRIOR_SIGMA = np.array([30.0, 30.0, 5.0, 5.0])


@pytest.fixture(scope="module")
def footprint(quick):
    return Footprint.of(quick)


def _track(footprint, prior=TARGET, q=0.5, sigma=PRIOR_SIGMA) -> LocalTrack:
    tracker = Tracker(NODES, prior, sigma, FRAME_S, q)
    tracker.predict()
    return LocalTrack(tracker, 0, footprint, PRIOR_SIGMA)


def _truth(frame: int) -> np.ndarray:
    t = (frame + 0.5) * FRAME_S
    return TARGET[:2] + TARGET[2:] * t


def _miss(frame: int, sensed_w: float) -> NodeEstimate:
    return NodeEstimate(
        frame, 0, 0, False, False, None, None, None, None, None, None, None, None,
        sensed_w, (sensed_w,),
    )  # fmt: skip


def _hit(frame: int, aim) -> NodeEstimate:
    """An exact measurement of the true target, angle off the beam ``aim`` pointed."""
    d = _truth(frame) - NODES[0]
    r = float(np.hypot(*d))
    vr = float(d @ TARGET[2:]) / r
    u = math.sin(math.atan2(d[1], d[0]) - aim.pointing_rad)
    return NodeEstimate(
        frame, 0, 0, True, False, r, vr, u, 0.0, 20.0, 0.5, 0.5, 1e-3, 1e-15, (1e-15,),
        gate_start=aim.gate_start, pointing_rad=aim.pointing_rad,
    )  # fmt: skip


def _lost(footprint) -> tuple[LocalTrack, int]:
    """A track that lost the target on expected misses, and the first frame it searches."""
    track, k = _track(footprint), 0
    while not track.searching:
        track.aim(k)
        track.observe(_miss(k, QUIET_W))
        k += 1
    return track, k


QUIET_W = 1e-30  # heard in the channel: any echo would be far above it (a detection expected)
LOUD_W = 1.0  # no echo could be seen over it


def test_a_track_aims_its_gate_and_beam_at_its_own_prediction(footprint):
    track = _track(footprint)
    aim = track.aim(0)
    x = track.state
    r = float(np.hypot(*(x[:2] - NODES[0])))
    assert aim.mode == "track"
    assert aim.gate_start == footprint.gate_start(r)
    assert aim.pointing_rad == pytest.approx(math.atan2(x[1], x[0]))
    # the predicted echo sits mid-way in the valid lags
    lag = r / footprint.range_bin_m - aim.gate_start  # echo delay in samples into the gate
    assert abs(lag - footprint.span_samples / 2) <= 0.5


def test_expected_detections_missed_lose_the_track_and_start_a_search(footprint):
    track = _track(footprint)
    for k in range(local.MISS_LIMIT):
        assert not track.searching
        aim = track.aim(k)
        est = track.observe(_miss(k, QUIET_W))
        assert est.dwell_mode == aim.mode == "track"
    assert track.searching and est.track_losses == 1 and est.acquisitions == 0
    # the search: the prediction's own cell first, then cells one gate span and one
    # beamwidth apart, each once, inside the disc the target can have reached since the
    # node last saw it (here: the prior cue, at the fastest speed the cue allows)
    step = 2 * footprint.hold_m / footprint.range_bin_m
    cells = []
    for k in range(local.MISS_LIMIT, local.MISS_LIMIT + 12):
        x = track.state
        r, bearing = float(np.hypot(*x[:2])), math.atan2(x[1], x[0])
        aim = track.aim(k)
        assert aim.mode == "search"
        i = (aim.gate_start - footprint.gate_start(r)) / step
        j = (aim.pointing_rad - bearing) / footprint.beamwidth_rad
        assert abs(i - round(i)) < 0.05 and abs(j - round(j)) < 1e-9
        cells.append((round(i), round(j)))
        cell_m = np.array([math.cos(aim.pointing_rad), math.sin(aim.pointing_rad)]) * (
            r + round(i) * 2 * footprint.hold_m
        )
        reach = footprint.hold_m + track.max_speed_mps * (k + 0.5) * FRAME_S
        cell_size = footprint.hold_m + 0.5 * footprint.beamwidth_rad * r
        assert np.hypot(*(cell_m - TARGET[:2])) <= reach + cell_size + 20.0
        track.observe(_miss(k, QUIET_W))
    # one pass over the raster, then the next (round the moved prediction) from its centre
    one_pass = cells[: cells.index((0, 0), 1)] if (0, 0) in cells[1:] else cells
    assert cells[0] == (0, 0) and len(set(one_pass)) == len(one_pass) >= 5
    assert {(0, 1), (0, -1), (1, 0), (-1, 0)} <= set(one_pass)


def test_a_search_detection_not_confirmed_is_a_false_alarm(footprint):
    """One detection in a search frame is only tentative: the next frame dwells on it; if
    that frame brings nothing, the search goes on from where it was (no acquisition, the
    track as before)."""
    track, k = _lost(footprint)
    aim = track.aim(k)
    before = track.state
    r_pred = float(np.hypot(*before[:2]))
    false = dataclasses_replace(_hit(k, aim), range_m=r_pred + 150.0, sin_angle=0.0)
    track.observe(false)
    assert track.searching and track.tentative is not None
    dwell = track.aim(k + 1)
    assert dwell.mode == "search"  # on the tentative detection
    est = track.observe(_miss(k + 1, QUIET_W))
    assert track.searching and track.tentative is None and est.acquisitions == 0
    # the track went on from where it was before the false alarm (two frames later)
    assert np.allclose(track.state[:2], before[:2] + before[2:] * 2 * FRAME_S, atol=1e-6)


def test_misses_on_a_channel_too_poor_to_see_the_target_do_not_lose_it(footprint):
    """A node that could not have seen the echo coasts on its prediction (small process
    noise keeps the region inside the gate and the beam for these frames)."""
    track = _track(footprint, q=1e-4, sigma=np.array([5.0, 5.0, 0.1, 0.1]))
    for k in range(4 * local.MISS_LIMIT):
        assert track.aim(k).mode == "track"
        est = track.observe(_miss(k, LOUD_W))
    assert est.track_losses == 0 and not track.searching


def test_a_region_outgrowing_the_gate_is_a_loss(footprint):
    """Coasting on a poor channel with a large manoeuvre allowance: the prediction's region
    soon exceeds what one gate and beam hold, and that is counted as a loss."""
    track = _track(footprint, q=2000.0)
    for k in range(200):
        track.aim(k)
        est = track.observe(_miss(k, LOUD_W))
        if track.searching:
            break
    assert track.searching and est.track_losses == 1 and track.misses == 0


def test_a_search_that_finds_the_target_acquires_it(footprint):
    track, k = _lost(footprint)
    aim = track.aim(k)  # the centre cell: the prediction, near enough to see the target
    est = track.observe(_hit(k, aim))
    assert track.searching and est.acquisitions == 0  # tentative: the next frame confirms
    aim = track.aim(k + 1)
    est = track.observe(_hit(k + 1, aim))
    assert not track.searching
    assert (est.track_losses, est.acquisitions, est.dwell_mode) == (1, 1, "search")
    assert track.aim(k + 2).mode == "track"


def test_a_fresh_cue_restarts_only_a_searching_track(footprint):
    fix = np.array([6000.0, 3000.0])
    tracking = _track(footprint)
    before = tracking.aim(0, None)
    tracking2 = _track(footprint)
    assert tracking2.aim(0, TargetCue(0, fix)) == before  # a tracking node keeps its own

    # a node that starts far off (its prior does not fit: it starts searching, no loss)
    lost = _track(footprint, sigma=np.array([3000.0, 3000.0, 50.0, 50.0]))
    assert lost.searching and lost.track_losses == 0
    stale = lost.aim(5, TargetCue(4, fix))  # a fix for another frame is not a cue
    assert stale.mode == "search"
    aim = lost.aim(6, TargetCue(6, fix, np.array([0.0, 100.0])))
    assert aim.mode == "cue"
    assert aim.pointing_rad == pytest.approx(math.atan2(fix[1], fix[0]))
    assert aim.gate_start == footprint.gate_start(float(np.hypot(*fix)))
    assert np.allclose(lost.state, [6000.0, 3000.0, 0.0, 100.0])


def test_raster_order_is_centre_first_and_covers_every_cell():
    cells = raster(2, 1)
    assert cells[0] == (0, 0) and len(set(cells)) == len(cells) == 5 * 3
    ring = [max(abs(i) / 2.5, abs(j) / 1.5) for i, j in cells]
    assert ring[1] <= ring[-1]


def test_observe_returns_the_estimate_with_only_the_tracks_fields_set(footprint):
    """observe builds its result with NodeEstimate's constructor from every field as
    measured (all but the last three) plus the track's three: the same estimate
    dataclasses.replace gives, through lost, search and tracking frames."""
    names = [f.name for f in fields(NodeEstimate)]
    assert names[-3:] == ["dwell_mode", "track_losses", "acquisitions"]
    track = _track(footprint)
    for k in range(3 * local.MISS_LIMIT):
        aim = track.aim(k)
        measured = _hit(k, aim) if k >= local.MISS_LIMIT else _miss(k, QUIET_W)
        est = track.observe(measured)
        assert est == dataclasses_replace(
            measured,
            dwell_mode=track.mode,
            track_losses=track.track_losses,
            acquisitions=track.acquisitions,
        )
    assert track.track_losses == track.acquisitions == 1


def test_polar_follows_every_change_of_state(footprint):
    """The cached polar prediction is the one of the tracker's current x and P: after a
    predict, an update and a restart it equals a fresh track's on the same state."""
    track = _track(footprint)
    fresh = _track(footprint)
    for change in (
        lambda t: t.predict(),
        lambda t: t.update([_hit(1, track.aim(1))]),
        lambda t: t.reset_to(TARGET + 50.0, PRIOR_SIGMA),
    ):
        track._polar()
        change(track.tracker)
        fresh.tracker.x, fresh.tracker.P = track.tracker.x.copy(), track.tracker.P.copy()
        assert track._polar() == fresh._polar()
