"""A node's own track of the target, and where it aims its range gate and beam.

Every node keeps one (``crn_hil.run.node.Node``): a constant-velocity EKF
(``crn_hil.tracking.tracker.Tracker``) fed only with the node's own estimates — range,
radial velocity and the monopulse angle off the beam it pointed — and started from the
public prior cue every actor gets. Before each frame it aims (``aim``):

* **track**: gate and beam on its own prediction for the frame, as long as the
  prediction's ``SEARCH_SIGMAS``-sigma region fits in what one frame covers (the gate holds
  ranges within ``Footprint.hold_m`` of the range it is placed for, the beam is the target's
  within half its 3 dB beamwidth);
* **search**: once the track is lost, a raster of gate and beam positions, one cell per
  frame: range cells one gate span (2 ``hold_m``) apart, beam cells one beamwidth apart,
  centred on the track's prediction (its own cell first, then outwards by normalised
  distance) and covering the region the target can have reached since the node last saw
  it: a disc round that detection (or round the prior cue, for a node that never saw the
  target) whose radius grows at the fastest speed the prior cue allows (its speed plus
  three sigmas) from one gate half-span. Cells outside the unambiguous swath or the disc
  are skipped; the raster grows while nothing is found. In every search frame the track's
  position uncertainty is the disc and its velocity uncertainty that speed, so the EKF's
  gate admits what the search finds;
* **cue**: a searching node whose policy hands it a target fix for this very frame (a
  ``TargetCue``: H-ETP's fed-back position, C-ETP's when the CC sends it) restarts its
  track at the fix, with the prior cue's uncertainty, and aims there first.

After the frame (``observe``) the node's estimate updates the track (the EKF's chi-square
gate decides whether the detection is the target), the track is predicted to the next
frame, and:

* a tracking node **loses** the target when the predicted region no longer fits the gate
  and the beam, or when ``MISS_LIMIT`` frames in a row that should have detected it did not:
  frames whose expected post-integration SINR (the radar equation at the predicted range,
  over the interference plus noise the node heard in its channel) was at least
  ``EXPECT_POST_DB`` (where Pd is about 0.99) and that brought no accepted detection
  (collided frames and frames that expected less do not count either way). A node on a
  channel too poor to see the target coasts on its prediction rather than search;
* a searching node **acquires** it when a detection is accepted and the updated
  prediction fits again (an accepted detection whose region still does not fit restarts
  the raster round the updated prediction).

A node whose prior does not fit starts searching (no loss counted). The counts go into
every estimate the node sends (``track_losses``, ``acquisitions``), with the frame's
``dwell_mode``: nothing of a loss is hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache
from operator import attrgetter

import numpy as np

from crn_hil.messages import NodeEstimate
from crn_hil.rf.footprint import Footprint
from crn_hil.tracking.tracker import Tracker

SEARCH_SIGMAS = 3.0  # the region a gate and a beam must cover, in sigmas of the prediction
EXPECT_POST_DB = 16.0  # a detection is expected above this post-integration SINR (Pd ~ 0.99)
MISS_LIMIT = 5  # expected detections missed in a row after which a track is lost
#: an estimate's fields as measured: all of NodeEstimate's but the last three (dwell_mode,
#: track_losses, acquisitions), which its node's own track sets (``LocalTrack.observe``);
#: the values in field order, for NodeEstimate's constructor (a fraction of
#: dataclasses.replace's cost)
_measured = attrgetter(*(f.name for f in fields(NodeEstimate)[:-3]))


@dataclass(frozen=True)
class TargetCue:
    """A target fix a node's policy gives it: the position (m) at mid-frame ``frame`` and,
    when sent, the velocity (m/s) to extrapolate it with."""

    frame: int
    position_m: np.ndarray
    velocity_mps: np.ndarray | None = None

    def position_at(self, frame: int, frame_s: float) -> np.ndarray:
        """The fix at mid-frame ``frame``: extrapolated with the velocity if there is one,
        else held."""
        if self.velocity_mps is None:
            return self.position_m
        return self.position_m + self.velocity_mps * frame_s * (frame - self.frame)


@dataclass(frozen=True)
class Aim:
    """Where a node points in one frame, and why (``NodeEstimate.dwell_mode``)."""

    gate_start: int
    pointing_rad: float
    mode: str


@lru_cache(maxsize=64)
def raster(cells_range: int, cells_beam: int) -> tuple[tuple[int, int], ...]:
    """Offsets (range cell, beam cell) of a search raster of +-``cells_range`` x
    +-``cells_beam`` cells, nearest the centre first (normalised distance, then row order)."""
    a, b = cells_range + 0.5, cells_beam + 0.5
    keyed = sorted(
        ((i / a) ** 2 + (j / b) ** 2, i, j)
        for i in range(-cells_range, cells_range + 1)
        for j in range(-cells_beam, cells_beam + 1)
    )
    return tuple((i, j) for _, i, j in keyed)


class LocalTrack:
    """Node ``node``'s own track: ``aim`` before a frame, ``observe`` its estimate after.

    ``tracker`` is the node's EKF, at mid-frame 0 from the public prior cue; ``prior_sigma``
    (4,) the prior cue's errors, which a restart at a cue takes over."""

    def __init__(self, tracker: Tracker, node: int, footprint: Footprint, prior_sigma: np.ndarray):
        self.tracker = tracker
        self.node = node
        self.node_m = tuple(float(v) for v in tracker.nodes_m[node])
        self.fp = footprint
        self.prior_sigma = np.asarray(prior_sigma, dtype=float)
        # (x, P, _polar of them): the last state _polar worked on
        self._polar_cache: tuple[np.ndarray, np.ndarray, tuple[float, ...]] | None = None
        x = tracker.state
        # the fastest the target can fly, as far as the public prior cue tells
        self.max_speed_mps = math.hypot(x[2], x[3]) + SEARCH_SIGMAS * float(max(prior_sigma[2:]))
        self.seen_m, self.seen_s = x[:2], 0.5 * tracker.frame_s  # where it was last known
        self.searching = not self._holds()
        self.step = 0  # the next raster cell while searching
        self.misses = 0
        self.track_losses = 0
        self.acquisitions = 0
        self.mode = "track"  # how the current frame was aimed
        self.aimed_range_m = 0.0  # the range the current frame's gate was placed for
        self.reach_m = 0.0  # while searching: the region's radius round seen_m this frame
        # while a search detection waits for its confirmation: the track before it
        self.tentative: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def state(self) -> np.ndarray:
        """[x, y, vx, vy] predicted to mid-frame of the frame being aimed."""
        return self.tracker.state

    def _polar(self) -> tuple[float, float, float, float]:
        """(range m, bearing rad, range sigma m, bearing sigma rad) of the prediction;
        worked out once per state (the tracker replaces x and P, never changes them in
        place, so the same objects are the same state)."""
        x, p = self.tracker.x, self.tracker.P
        cached = self._polar_cache
        if cached is not None and cached[0] is x and cached[1] is p:
            return cached[2]
        x0, x1 = x[:2].tolist()
        (pxx, pxy), (_, pyy) = p[:2, :2].tolist()
        dx, dy = x0 - self.node_m[0], x1 - self.node_m[1]
        r = max(math.hypot(dx, dy), 1.0)
        cx, cy = dx / r, dy / r  # radial unit vector; the tangential one is (-cy, cx)
        var_r = cx * cx * pxx + 2 * cx * cy * pxy + cy * cy * pyy
        var_t = cy * cy * pxx - 2 * cx * cy * pxy + cx * cx * pyy
        polar = r, math.atan2(dy, dx), math.sqrt(max(var_r, 0.0)), math.sqrt(max(var_t, 0.0)) / r
        self._polar_cache = (x, p, polar)
        return polar

    def _holds(self) -> bool:
        """The prediction's region fits in one gate and one beam."""
        _, _, sigma_r, sigma_b = self._polar()
        fits_gate = SEARCH_SIGMAS * sigma_r <= self.fp.hold_m
        return fits_gate and SEARCH_SIGMAS * sigma_b <= 0.5 * self.fp.beamwidth_rad

    def _reach_m(self, frame: int) -> float:
        """Radius of the disc round ``seen_m`` the target can have reached by ``frame``."""
        since_s = (frame + 0.5) * self.tracker.frame_s - self.seen_s
        return self.fp.hold_m + self.max_speed_mps * max(since_s, 0.0)

    def _extent(self, r_m: float, spread_m: float) -> tuple[int, int]:
        """Raster half-sizes (range cells, beam cells) covering ``spread_m`` round a centre
        at range ``r_m``."""
        fp = self.fp
        span_r, span_b = 2 * fp.hold_m, fp.beamwidth_rad
        a = math.ceil(max(spread_m - fp.hold_m, 0.0) / span_r)
        half_angle = math.asin(spread_m / r_m) if spread_m < r_m else math.pi
        b = math.ceil(max(half_angle - 0.5 * span_b, 0.0) / span_b)
        a = min(max(a, 1), math.ceil(fp.max_range_m / span_r))
        return a, min(max(b, 1), int(math.pi // span_b))

    def _search_cell(self, frame: int) -> tuple[float, float]:
        """(range m, bearing rad) of the next raster cell inside the swath and the disc."""
        fp = self.fp
        r, bearing = self._polar()[:2]
        x = self.tracker.x
        off_m = math.hypot(x[0] - self.seen_m[0], x[1] - self.seen_m[1])
        self.reach_m = self._reach_m(frame)
        cells = raster(*self._extent(r, self.reach_m + off_m))
        for _ in range(len(cells)):
            i, j = cells[self.step % len(cells)]
            self.step += 1
            cell_r, cell_b = r + i * 2 * fp.hold_m, bearing + j * fp.beamwidth_rad
            if not 0.0 <= cell_r <= fp.max_range_m:
                continue
            dx = self.node_m[0] + cell_r * math.cos(cell_b) - self.seen_m[0]
            dy = self.node_m[1] + cell_r * math.sin(cell_b) - self.seen_m[1]
            cell_m = fp.hold_m + 0.5 * fp.beamwidth_rad * cell_r  # the cell's own half-size
            if math.hypot(dx, dy) <= self.reach_m + cell_m:
                return cell_r, cell_b
        return min(r, fp.max_range_m), bearing  # (the prediction is always inside)

    def aim(self, frame: int, cue: TargetCue | None = None) -> Aim:
        """Gate and beam for ``frame`` (the track is predicted to its mid-frame)."""
        if self.searching and cue is not None and cue.frame == frame:
            x = self.tracker.state
            vel = x[2:] if cue.velocity_mps is None else cue.velocity_mps
            self.tracker.reset_to(np.concatenate([cue.position_m, vel]), self.prior_sigma)
            self.mode, self.step = "cue", 1
            r, bearing = self._polar()[:2]
        elif self.searching and self.tentative is None:
            self.mode = "search"
            r, bearing = self._search_cell(frame)
        elif self.searching:  # a dwell on the tentative detection of the last frame
            self.mode = "search"
            r, bearing = self._polar()[:2]
        else:
            self.mode = "track"
            r, bearing = self._polar()[:2]
        self.aimed_range_m = r
        pointing = math.atan2(math.sin(bearing), math.cos(bearing))
        return Aim(self.fp.gate_start(r), pointing, self.mode)

    def _spread(self) -> tuple[np.ndarray, np.ndarray]:
        """Give the track the search region's uncertainty (position: the disc and the
        prediction's offset from its centre; velocity: the fastest speed); return the
        track as it was."""
        x, p = self.tracker.x.copy(), self.tracker.P.copy()
        off_m = math.hypot(x[0] - self.seen_m[0], x[1] - self.seen_m[1])
        spread_m, v = self.reach_m + off_m, self.max_speed_mps
        self.tracker.reset_to(x, np.array([spread_m, spread_m, v, v]))
        return x, p

    def _search_outcome(self, accepted: bool, before) -> None:
        """A searching node after its frame: a search detection is tentative and the next
        frame dwells on it; two in a row (or one on a cue) are the target, and acquire it
        once the track fits again; a tentative detection not confirmed was a false alarm,
        and the search goes on from the track it had."""
        if before is not None:  # a search frame
            if accepted:
                self.tentative = before
            return
        confirming, self.tentative = self.tentative, None
        if accepted and self._holds():
            self.searching = False
            self.acquisitions += 1
        elif accepted:
            self.step = 0  # search again, round the updated prediction
        elif confirming is not None:
            self.tracker.reset_to(confirming[0], np.ones(4))
            self.tracker.P = confirming[1]
            self.tracker.predict()  # the frame of the tentative detection, then this one
            self.tracker.predict()

    def _expected(self, estimate: NodeEstimate) -> bool:
        """The frame was aimed on the track and should have detected the target."""
        if self.mode != "track" or estimate.collided:
            return False
        sensed_w = estimate.sensed_power_w[estimate.channel]
        post = self.fp.expected_post_sinr(self.aimed_range_m, estimate.channel, sensed_w)
        return post >= 10 ** (EXPECT_POST_DB / 10)

    def observe(self, estimate: NodeEstimate) -> NodeEstimate:
        """Update with the node's own estimate of the frame just aimed, predict to the next
        frame, decide loss or acquisition; return the estimate with the track's state."""
        before = None
        if self.mode == "search" and self.tentative is None:
            before = self._spread()  # the track is the region the search covers
        accepted = self.tracker.update([estimate]) > 0
        if accepted and before is None:  # a search detection is only tentative
            self.seen_m = self.tracker.state[:2]
            self.seen_s = (estimate.frame + 0.5) * self.tracker.frame_s
        self.tracker.predict()
        if accepted:
            self.misses = 0
        elif self._expected(estimate):
            self.misses += 1
        if self.searching:
            self._search_outcome(accepted, before)
        elif not self._holds() or self.misses >= MISS_LIMIT:
            self.searching = True
            self.track_losses += 1
            self.step = 0
        return NodeEstimate(
            *_measured(estimate),
            dwell_mode=self.mode,
            track_losses=self.track_losses,
            acquisitions=self.acquisitions,
        )
