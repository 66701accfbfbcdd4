"""When a run has converged (pure; used by the engine and the report).

A frame is *good* when the true utility of the chosen matching (collisions included) is
within ``tolerance`` of the optimal utility of that frame: ``U >= (1 - tolerance) U*``.
Two tolerances are reported: ``TOLERANCE`` (5 %) and ``TOLERANCE_1DB`` (within 1 dB,
``U >= 10^(-0.1) U*``, i.e. 20.6 %).
The convergence frame is the first good frame k such that at least ``fraction`` of the
frames from k to the end are good *and* at least ``fraction`` of the ``min_tail`` frames
from k on are good, with at least ``min_tail`` frames left; ``None`` if there is no such
frame. The second condition keeps a long run from absorbing an early bad stretch (5 % of
700 frames would hide a whole 35-frame exploration phase at frame 0).

Why a utility tolerance and not "the optimal matching": the optimal matching of the true
SINR changes as the target moves and the interference drifts, and two channels are often
within a fraction of a dB of each other, so the exact optimum flips between near-ties
that cost nothing. A policy that committed (C-ETC, ETP) then looks "unconverged" for a
difference no one could measure. 5 % of utility is below the per-frame SINR estimation
noise of a node. ``min_tail`` keeps a lucky last few frames (Random) from counting.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

TOLERANCE = 0.05
TOLERANCE_1DB = 1.0 - 10.0 ** (-0.1)
FRACTION = 0.95
MIN_TAIL = 50


def good_frames(
    utility: Sequence[float], optimal_utility: Sequence[float], tolerance: float = TOLERANCE
) -> np.ndarray:
    u = np.asarray(utility, dtype=float)
    u_star = np.asarray(optimal_utility, dtype=float)
    return u >= (1.0 - tolerance) * u_star


def convergence_frame(
    utility: Sequence[float],
    optimal_utility: Sequence[float],
    tolerance: float = TOLERANCE,
    fraction: float = FRACTION,
    min_tail: int = MIN_TAIL,
) -> int | None:
    """The first frame after which >= ``fraction`` of the remaining frames are good."""
    good = good_frames(utility, optimal_utility, tolerance).astype(float)
    k = good.size
    if k == 0:
        return None
    w = min(min_tail, k)
    tail_good = np.cumsum(good[::-1])[::-1]  # good frames in [j, K)
    tail_len = np.arange(k, 0, -1)
    csum = np.concatenate([[0.0], np.cumsum(good)])
    head = np.arange(k)
    window_good = csum[np.minimum(head + w, k)] - csum[head]  # good frames in [j, j + w)
    ok = (
        (good > 0)
        & (tail_len >= w)
        & (tail_good >= fraction * tail_len - 1e-9)
        & (window_good >= fraction * w - 1e-9)
    )
    hits = np.nonzero(ok)[0]
    return int(hits[0]) if hits.size else None
