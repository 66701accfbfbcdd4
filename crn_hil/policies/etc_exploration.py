"""The exploration shared by the ETC family (C-ETC, C-ETP, H-ETP, ETP).

After Mehrabian et al. (AISTATS 2020), with the CC in place of the leader. The first list
of matchings is the N cyclic shifts (every (node, channel) pair once, no collision), known
to every node before frame 0. In epoch p every matching of the list is played for a block
of ``block_frames(p)`` frames (``epoch_base * epoch_growth ** (p - 1)``). After the epoch
the CC eliminates edges (see :func:`eliminate`) and sends each node its channel in every
matching of the next list (counted feedback). A list of one matching is the commit; the
CC then also sends every node an uncounted, empty ``commit`` notice
(:func:`crn_hil.policies.base.commit_notices`), by which the run's metrics learn the
commit frame.

What the CC learns per edge (m, n) is the channel metric gamma / P_hat (1/W): the
frame's SINR over the echo power the radar equation predicts (:func:`channel_sample`).
A frame in which the node detected the target gives the measured SINR over P_hat at the
node's own range; a frame in which it missed gives the SINR its own measurements imply,
1 / L_hat with L_hat the interference-plus-noise power it measured in its range gate (its
P_hat / L_hat over P_hat). A miss so earns the SINR the channel had, not zero: in a
detection-limited spectrum half the pairs miss, and zeros made the per-edge means mostly
a count of misses.

Both halves run the same schedule from the same public parameters, so the only thing that
crosses between them is the list message (``kind = "etc-list"``). What a policy does after
the commit is a hook in the subclasses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from crn_hil.messages import Feedback, NodeEstimate, TrackState
from crn_hil.policies.base import (
    CoordinatorHalf,
    NodeHalf,
    Param,
    PolicySetup,
    TruthAhead,
    commit_notices,
    inbox_of_kind,
)
from crn_hil.policies.matching import best_matching, cyclic_shifts, utility

#: parameters every ETC-family policy has
EXPLORATION_PARAMS: dict[str, Param] = {
    "epoch_base": Param(1, "frames each listed matching is played in epoch 1", low=1),
    "epoch_growth": Param(
        2.0, "block growth per epoch: block(p) = epoch_base * epoch_growth^(p-1)", low=1.0
    ),
    "confidence_scale": Param(
        2.0, "multiplier of the confidence widths used for elimination", low=0.0
    ),
    "max_epochs": Param(5, "after this many epochs commit to the best estimated matching", low=1),
    "tolerance": Param(
        0.05,
        "relative utility gap not worth exploring for (epsilon-optimal elimination)",
        low=0.0,
        high=1.0,
    ),
    "horizon_frames": Param(
        0,
        "frames after an epoch over which matchings are compared (the fused track "
        "extrapolated at constant velocity); 0 = to the end of the run",
        low=0,
    ),
}

LIST_KIND = "etc-list"
_EXCLUDED = -1e300  # weight of an eliminated edge in the assignment
#: a sample further than this (dB) from what the node's other measurements make plausible
#: is a gross error: the gate's level against listening, the echo against the radar equation
GROSS_DB = 10.0
#: an interference-plus-noise level below this (W) is no measurement (far below kTB)
_MIN_LEVEL_W = 1e-290
#: samples are held relative to the first one; a ratio outside [1/LIMIT, LIMIT] is rejected,
#: so every sum and square stays finite however long the run
_RATIO_LIMIT = 1e30


def block_frames(params: dict, epoch: int) -> int:
    """Frames each listed matching is played for in epoch ``epoch`` (1-based)."""
    base = int(params["epoch_base"])
    growth = float(params["epoch_growth"])
    return max(1, int(round(base * growth ** (epoch - 1))))


def reward(estimate: NodeEstimate) -> float:
    """Linear per-sample SINR the node measured; a miss or a collision earns 0 (Musical
    Chairs' reward; the exploration learns :func:`channel_sample` instead)."""
    if not estimate.detected or estimate.collided or estimate.sinr_db is None:
        return 0.0
    return float(10.0 ** (estimate.sinr_db / 10.0))


def _finite_positive(x: float) -> bool:
    return math.isfinite(x) and x > 0.0


def channel_sample(setup: PolicySetup, e: NodeEstimate) -> float | None:
    """The frame's sample of edge (node, channel)'s metric gamma / P_hat in 1/W, or None.

    None for a collision (another node's pulses say nothing about the channel) and for a
    gross error: a level that is not finite and above 1e-290 W, or an in-gate level more than
    ``GROSS_DB`` from what passive listening found in the channel. Detected:
    ``gamma_hat / P_hat(r_hat)`` with ``r_hat`` the node's own range, unless the echo power
    it implies is more than ``GROSS_DB`` from the radar equation's (a false alarm or a
    gross range error), which counts as a miss. Missed: ``1 / L_hat``, the in-gate
    interference-plus-noise level.
    """
    if e.collided:
        return None
    level = float(e.noise_power_w)
    listened = float(e.sensed_power_w[e.channel]) if len(e.sensed_power_w) > e.channel else level
    if not (_finite_positive(level) and _finite_positive(listened)) or level < _MIN_LEVEL_W:
        return None
    level_db = 10.0 * math.log10(level)
    if abs(level_db - 10.0 * math.log10(listened)) > GROSS_DB:
        return None
    inverse = 1.0 / level
    if not e.detected or e.sinr_db is None or e.range_m is None:
        return inverse
    if not (math.isfinite(e.sinr_db) and math.isfinite(e.range_m)):
        return inverse
    p_hat = float(setup.predicted_echo_w(np.array([e.range_m]))[0, e.channel])
    if not _finite_positive(p_hat):
        return inverse
    p_hat_db = 10.0 * math.log10(p_hat)
    if abs(e.sinr_db + level_db - p_hat_db) > GROSS_DB:  # echo power against the equation's
        return inverse
    return 10.0 ** ((e.sinr_db - p_hat_db) / 10.0)


class EdgeStats:
    """Running mean and spread of every edge's samples (Welford), finite by construction.

    Samples are held as ratios to the first accepted one; a sample that is not finite and
    positive, or a ratio outside [1/1e30, 1e30], is rejected (counted in ``rejected``), so
    no sum or square can overflow however long the run; means and spreads come back in the
    samples' units.
    """

    def __init__(self, nodes: int, channels: int):
        self.counts = np.zeros((nodes, channels), dtype=int)
        self._mean = np.zeros((nodes, channels))
        self._m2 = np.zeros((nodes, channels))
        self.ref = 0.0
        self.rejected = 0

    def add(self, m: int, n: int, sample: float) -> None:
        if not _finite_positive(sample):
            self.rejected += 1
            return
        if self.ref == 0.0:
            self.ref = sample
        x = sample / self.ref
        if not 1.0 / _RATIO_LIMIT < x < _RATIO_LIMIT:
            self.rejected += 1
            return
        c = self.counts[m, n] + 1
        d = x - self._mean[m, n]
        self._mean[m, n] += d / c
        self._m2[m, n] += d * (x - self._mean[m, n])
        self.counts[m, n] = c

    def means(self) -> np.ndarray:
        """(M, N) mean per edge, in the samples' units (0 where no sample)."""
        return self._mean * self.ref

    def relative(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, unbiased variance) per edge relative to the reference (0 where < 2)."""
        c = self.counts
        var = np.where(c >= 2, self._m2 / np.maximum(c - 1, 1), 0.0)
        return self._mean.copy(), var


def confidence_widths(
    mean: np.ndarray, var: np.ndarray, counts: np.ndarray, scale: float
) -> np.ndarray:
    """Per-edge confidence widths ``scale * s_e / sqrt(c_e)``, in ``mean``'s units.

    The SINR scale is not [0, 1] and the variations are multiplicative (drift, bursts,
    estimation noise), so the spread is empirical: ``s_e = max(std_e, rho * mean_e)`` with
    ``std_e`` the edge's own sample standard deviation and ``rho`` the median relative
    standard deviation over edges with two or more samples (robust to the few bursty
    channels; 1.0 while no edge has two samples). An edge without a sample gets the
    largest mean as its width, so it is not eliminated on no evidence.
    """
    c = np.maximum(counts, 1)
    ok = (counts >= 2) & (mean > 0)
    rho = float(np.sqrt(np.median(var[ok] / mean[ok] ** 2))) if np.any(ok) else 1.0
    spread = np.where(counts >= 2, np.maximum(np.sqrt(var), rho * mean), rho * mean)
    width = scale * spread / np.sqrt(c)
    return np.where(counts > 0, width, float(np.max(mean, initial=0.0)))


def best_through_edge(w: np.ndarray, m: int, n: int) -> tuple[int, ...]:
    """The best matching on ``w`` that assigns node ``m`` to channel ``n``."""
    rest = np.delete(np.delete(w, m, axis=0), n, axis=1)
    sub = best_matching(rest) if rest.shape[0] else ()
    cols = [c for c in range(w.shape[1]) if c != n]
    out = []
    it = iter(sub)
    for row in range(w.shape[0]):
        out.append(n if row == m else cols[next(it)])
    return tuple(out)


def eliminate(
    mean: np.ndarray, width: np.ndarray, alive: np.ndarray, tolerance: float = 0.0
) -> tuple[np.ndarray, list[tuple[int, ...]], tuple[int, ...]]:
    """One elimination step (docs/policies.md, "Exploration").

    ``pi*`` is the best matching on the estimated means over surviving edges. For every
    surviving edge (m, n) its best matching ``pi_mn`` is its weight plus an assignment on
    the means without row m and column n. The edge is eliminated when
    ``U(pi*) - U(pi_mn)`` exceeds the combined width ``sqrt(sum of width^2)`` over the
    edges in which the two matchings differ, less ``tolerance * U(pi*)``: an edge whose
    matching is, with that confidence, at most ``tolerance`` better than ``pi*`` is not
    worth more exploration (an epsilon-optimal elimination; with near-ties that drift in
    time the exact rule would never finish). Returns (alive, next list, pi*); the next list
    is the distinct best matchings of the surviving edges, sorted.
    """
    w = np.where(alive, mean, _EXCLUDED)
    star = best_matching(w)
    u_star = utility(mean, star)
    star_edges = set(enumerate(star))
    new_alive = alive.copy()
    matchings: set[tuple[int, ...]] = {star}
    for m, n in zip(*np.nonzero(alive), strict=True):
        m, n = int(m), int(n)
        if star[m] == n:
            continue
        pi = best_through_edge(w, m, n)
        if any(w[r, c] <= _EXCLUDED / 2 for r, c in enumerate(pi)):
            new_alive[m, n] = False
            continue
        diff = star_edges.symmetric_difference(enumerate(pi))
        combined = math.sqrt(sum(float(width[r, c]) ** 2 for r, c in diff))
        if u_star - utility(mean, pi) > combined - tolerance * u_star:
            new_alive[m, n] = False
        else:
            matchings.add(pi)
    return new_alive, sorted(matchings), star


def horizon_echo_w(
    setup: PolicySetup, state: TrackState, frame: int, horizon_frames: int
) -> np.ndarray:
    """(M, N) echo power the radar equation predicts, averaged over frames frame + 1 ..
    frame + H (H = ``horizon_frames``, 0 or beyond the run = to its end), with the fused
    state ``state`` of frame ``frame`` extrapolated at constant velocity.

    The mean of 1/r^4 over those frames is taken per node and turned back into a range,
    since the radar equation separates into a node part (1/r^4) and a channel part."""
    left = max(setup.frames - frame - 1, 1)
    h = left if horizon_frames <= 0 else min(horizon_frames, left)
    t_s = np.arange(1, h + 1) * setup.frame_s
    pos = (
        np.asarray(state.position_m)[None, :]
        + np.asarray(state.velocity_mps)[None, :] * t_s[:, None]
    )
    d = pos[:, None, :] - setup.node_positions_m[None, :, :]
    r = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1.0)  # (h, M)
    effective_m = np.mean(r**-4.0, axis=0) ** -0.25
    return setup.predicted_echo_w(effective_m)


class ExplorationCoordinatorHalf(CoordinatorHalf):
    """CC half of the ETC exploration; subclasses add what happens after the commit."""

    def reset(self, setup: PolicySetup, rng: np.random.Generator) -> list[Feedback]:
        self.setup = setup
        self.params = setup.params
        m, n = setup.nodes, setup.channels
        self.stats = EdgeStats(m, n)
        self.alive = np.ones((m, n), dtype=bool)
        self.list: list[tuple[int, ...]] = cyclic_shifts(m, n)  # known to all: not sent
        self.epoch = 1
        self.epoch_end = len(self.list) * block_frames(self.params, 1)  # first frame after
        self.committed: tuple[int, ...] | None = None
        self.commit_frame: int | None = None
        return []

    # -- learning ------------------------------------------------------------------------
    def _learn(self, estimates: Sequence[NodeEstimate]) -> None:
        for e in estimates:
            g = channel_sample(self.setup, e)
            if g is not None:
                self.stats.add(e.node, e.channel, g)

    def gamma_matrix(self) -> np.ndarray:
        """(M, N) per-edge channel metric: mean of gamma / P_hat in 1/W (0 where never
        sampled)."""
        return self.stats.means()

    def channel_metric(self) -> np.ndarray:
        """Gamma_bar (N,): the node-independent channel metric.

        Each node's row of gamma_hat / P_hat is first divided by its own median, then the
        channels are combined by the median over nodes (times the median node scale).
        Under the ordering assumption a row is a node factor times Gamma_n; the node
        factor (its own gain, and any bias of its range or SINR estimate) cancels, so
        edges played unequally often do not distort the ranking that the matching on
        W^Gamma depends on.
        """
        g = self.gamma_matrix()
        rows = []
        scales = []
        for m in range(g.shape[0]):
            pos = g[m][g[m] > 0]
            if pos.size:
                scales.append(float(np.median(pos)))
                rows.append(g[m] / scales[-1])
        if not rows:
            return np.zeros(g.shape[1])
        return np.median(np.array(rows), axis=0) * float(np.median(scales))

    def _next_list(self, frame: int, state: TrackState) -> tuple[list, tuple[int, ...]]:
        """The list for the next epoch and the best estimated matching, both on the rewards
        the edges are predicted to give over the horizon: the per-edge channel metric
        (stationary apart from interference changes) times the radar equation's echo power
        along the fused track, so the target's motion does not look like noise."""
        p_hat = horizon_echo_w(self.setup, state, frame, int(self.params["horizon_frames"]))
        mean, var = self.stats.relative()
        width = confidence_widths(
            mean, var, self.stats.counts, float(self.params["confidence_scale"])
        )
        if not np.any(self.stats.counts >= 2):  # no spread yet: replay, next block length
            return list(self.list), best_matching(p_hat * mean)
        self.alive, nxt, star = eliminate(
            p_hat * mean, p_hat * width, self.alive, tolerance=float(self.params["tolerance"])
        )
        return nxt, star

    # -- the protocol --------------------------------------------------------------------
    def update(
        self,
        frame: int,
        estimates: Sequence[NodeEstimate],
        state: TrackState,
        truth_next: TruthAhead | None = None,
    ) -> list[Feedback]:
        if self.committed is not None:
            return self.after_commit(frame, estimates, state)
        self._learn(estimates)
        if frame + 1 < self.epoch_end:
            return []
        nxt, star = self._next_list(frame, state)
        if self.epoch >= int(self.params["max_epochs"]):
            nxt = [star]
        self.list = nxt
        self.epoch += 1
        self.epoch_end = frame + 1 + len(nxt) * block_frames(self.params, self.epoch)
        out = [
            Feedback(frame + 1, m, LIST_KIND, tuple(float(p[m]) for p in nxt))
            for m in range(self.setup.nodes)
        ]
        if len(nxt) == 1:
            self.committed = nxt[0]
            self.commit_frame = frame + 1
            out += commit_notices(frame + 1, self.setup.nodes)
            out += self.on_commit(frame, estimates, state)
        return out

    def on_commit(
        self, frame: int, estimates: Sequence[NodeEstimate], state: TrackState
    ) -> list[Feedback]:
        """Extra messages for frame + 1 when the list shrinks to one matching."""
        return []

    def after_commit(
        self, frame: int, estimates: Sequence[NodeEstimate], state: TrackState
    ) -> list[Feedback]:
        """Messages for frame + 1 after the commit (C-ETC: none)."""
        return []


class ExplorationNodeHalf(NodeHalf):
    """Node half of the ETC exploration; subclasses choose the channel after the commit."""

    def reset(self, setup: PolicySetup, node: int, rng: np.random.Generator) -> None:
        self.setup = setup
        self.params = setup.params
        self.node = node
        self.list = [p[node] for p in cyclic_shifts(setup.nodes, setup.channels)]
        self.epoch = 1
        self.epoch_start = 0
        self.committed: int | None = None
        self.commit_frame: int | None = None

    def select(self, frame: int, inbox: Sequence[Feedback]) -> int:
        msg = inbox_of_kind(inbox, LIST_KIND)
        if msg is not None:
            self.list = [int(v) for v in msg.values]
            self.epoch += 1
            self.epoch_start = frame
            if len(self.list) == 1:
                self.committed = self.list[0]
                self.commit_frame = frame
        if self.committed is not None:
            return self.after_commit(frame, inbox)
        block = block_frames(self.params, self.epoch)
        index = ((frame - self.epoch_start) // block) % len(self.list)
        return self.list[index]

    def after_commit(self, frame: int, inbox: Sequence[Feedback]) -> int:
        """The channel after the commit (C-ETC: the committed one)."""
        return self.committed
