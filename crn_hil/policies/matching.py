"""Maximum-weight matchings nodes -> channels, with deterministic tie-breaking."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def best_matching(weights: np.ndarray) -> tuple[int, ...]:
    """Injective map maximising sum_m W[m, pi(m)] (linear weights, M <= N).

    Ties are broken deterministically: scipy's solver is deterministic for a given matrix,
    and every node solving the same matrix gets the same answer.
    """
    w = np.asarray(weights, dtype=float)
    rows, cols = linear_sum_assignment(w, maximize=True)
    out = np.empty(w.shape[0], dtype=int)
    out[rows] = cols
    return tuple(out.tolist())


def utility(weights: np.ndarray, matching: tuple[int, ...] | np.ndarray) -> float:
    w = np.asarray(weights, dtype=float)
    return float(sum(w[m, n] for m, n in enumerate(matching)))


def cyclic_shifts(nodes: int, channels: int) -> list[tuple[int, ...]]:
    """The N cyclic shifts pi_s(m) = (m + s) mod N: every (node, channel) pair, no collision."""
    return [tuple((m + s) % channels for m in range(nodes)) for s in range(channels)]
