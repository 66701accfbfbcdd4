"""Target tracking: a constant-velocity EKF over nodes' (range, radial velocity,
sin angle) measurements. Used by the CC (all nodes) and by every node on its own estimates
(crn_hil.tracking.local).

The predict step is filterpy's (``ExtendedKalmanFilter.predict``), written out with the same
numpy calls and checked bit for bit against filterpy in tests/test_tracking.py; filterpy is
the reference, not a run-time import (importing it pulls in scipy.stats, about 0.4 s of a
command's start-up).

The angle a node measures is the sine of the target's bearing off its beam's pointing
direction (monopulse, crn_hil.rf.antenna); every estimate carries the pointing it was
measured with (``NodeEstimate.pointing_rad``), and the update reads it from there.

Process noise. The target's manoeuvres are not modelled: the filter is constant-velocity
with white-acceleration noise of PSD q (m^2/s^3), which is the manoeuvre allowance. Over one
frame T it lets the velocity change by sqrt(q T), so a target turning at a_max is followed
when q ~ a_max^2 T: the default q = 0.5 allows about 3 m/s^2 at T = 52.4 ms, a 2 g turn
(a = 19.6 m/s^2) needs q ~ 20.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from functools import lru_cache

import numpy as np
from numpy.linalg import LinAlgError

try:  # numpy's own gufunc behind np.linalg.solve (private: a numpy without it falls back)
    from numpy.linalg import _umath_linalg
except ImportError:  # pragma: no cover - every numpy 1.26-2.x has it
    _umath_linalg = None

from crn_hil.messages import NodeEstimate

IEKF_ITERATIONS = 5
IEKF_TOLERANCE = 1e-5  # m and m/s: far below any error the track can have
# Floors on the measurement sigmas (range m, radial velocity m/s, sin angle). The CRB of a
# node within a few hundred metres of the target reaches micrometres, which leaves R, and so
# the innovation covariance, numerically singular; a floor far below every other error in
# the chain keeps the update well conditioned.
SIGMA_FLOOR = np.array([1e-3, 1e-3, 1e-5])
GATE_CHI2 = 21.1  # chi-square, 3 dof, p = 1e-4: a measurement beyond it is rejected


def cv_matrices(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition F and white-acceleration process noise Q for state [x, y, vx, vy]."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    q1 = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
    qm = np.zeros((4, 4))
    qm[np.ix_([0, 2], [0, 2])] = q1
    qm[np.ix_([1, 3], [1, 3])] = q1
    return f, qm


def stacked_measurement(
    x: list[float], nodes: list[list[float]], bores: list[float]
) -> tuple[np.ndarray, np.ndarray]:
    """h(x) = [range, radial velocity, sin(bearing - pointing)] seen from each node
    ``nodes[i]`` (x, y) with its beam pointing ``bores[i]``, stacked (3k,), and its Jacobian
    (3k, 4). Scalar math on lists: k is at most a handful of nodes, where numpy's per-call
    overhead would cost more than the arithmetic. Each node's rows depend on that node
    alone, so a subset of nodes gives exactly the subset of rows."""
    x0, x1, x2, x3 = x
    hx: list[float] = []
    jac: list[tuple[float, float, float, float]] = []
    for (nx, ny), bore in zip(nodes, bores, strict=True):
        dx, dy = x0 - nx, x1 - ny
        r2 = max(dx * dx + dy * dy, 1e-6)
        r = math.sqrt(r2)
        ux, uy = dx / r, dy / r
        rdot = ux * x2 + uy * x3
        hx += (r, rdot)
        jac += ((ux, uy, 0.0, 0.0), (x2 / r - rdot * dx / r2, x3 / r - rdot * dy / r2, ux, uy))
        rel = math.atan2(dy, dx) - bore
        c = math.cos(rel)
        hx.append(math.sin(rel))
        jac.append((-c * dy / r2, c * dx / r2, 0.0, 0.0))
    return np.array(hx), np.array(jac)


def _raise_singular(err: str, flag: int) -> None:
    raise LinAlgError("Singular matrix")


@np.errstate(call=_raise_singular, invalid="call", over="ignore", divide="ignore", under="ignore")
def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.linalg.solve(a, b) for float64 ``a`` (..., M, M) and ``b`` (..., M, K): the gufunc
    it calls, with the same signature and error state (a singular ``a`` raises
    LinAlgError), without its per-call checks and conversions, which cost more than the
    solve at these sizes (3 x 3 to 15 x 15). Bit-identical (tests/test_tracking.py)."""
    if _umath_linalg is None:  # pragma: no cover
        return np.linalg.solve(a, b)
    return _umath_linalg.solve(a, b, signature="dd->d")


@lru_cache(maxsize=16)
def _identity(n: int) -> np.ndarray:
    """np.eye(n), made once per size and read only (it is only ever added)."""
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def _node_of(estimate: NodeEstimate) -> int:
    return estimate.node


class Tracker:
    """CV EKF whose epoch is mid-frame; ``predict`` advances one frame, ``update`` fuses.

    ``nodes_m`` (M, 2): every node's position (an estimate's ``node`` indexes it). ``x``
    (4,) and ``P`` (4, 4) are the state and its covariance (filterpy's names); both are
    replaced, never changed in place, by ``predict``, ``update`` and ``reset_to``."""

    def __init__(
        self,
        nodes_m: np.ndarray,
        prior_state: np.ndarray,
        prior_sigma: np.ndarray,
        frame_s: float,
        process_noise: float,
    ):
        self.nodes_m = nodes_m
        self._nodes = np.asarray(nodes_m).tolist()
        self.frame_s = frame_s
        self.q = process_noise
        self.x = np.asarray(prior_state, dtype=float).copy()
        self.P = np.diag(np.asarray(prior_sigma, dtype=float) ** 2)
        self._first = True
        self._frame_fq = cv_matrices(frame_s, process_noise)

    def predict(self) -> None:
        """Advance to the next mid-frame (the prior is at t = 0, half a frame before).

        filterpy's ``ExtendedKalmanFilter.predict`` with B = 0, the same numpy calls in the
        same order (tests/test_tracking.py checks it bit for bit against filterpy): x = F x
        + B u, where adding B u = 0 turns a -0.0 into 0.0, and P = (F P) F' + Q."""
        if self._first:
            f, q = cv_matrices(0.5 * self.frame_s, self.q)
        else:
            f, q = self._frame_fq
        self._first = False
        self.x = np.dot(f, self.x) + 0.0
        self.P = np.dot(f, self.P).dot(f.T) + q

    def update(self, estimates: Iterable[NodeEstimate]) -> int:
        """Fuse every usable estimate (detected, not collided, inside the gate); return count.

        Each estimate's angle is taken against its own ``pointing_rad``. Each estimate is
        gated (chi-square, 3 dof) against the predicted measurement; the accepted ones are
        fused in one update with the stacked measurement and block-diagonal R (nodes'
        errors are independent). The update is an iterated EKF: it relinearises about the
        updated estimate (Gauss-Newton) so that a prior error of tens of metres against
        millimetre ranges leaves no linearisation error behind, and applies the update at
        the converged point."""
        usable = [e for e in estimates if e.detected and not e.collided]
        if not usable:
            return 0
        if len(usable) > 1:
            usable.sort(key=_node_of)  # stable: the order sorting all, then filtering gives
        x_pred, p_pred = self.x, self.P
        rows = np.array(
            [
                (e.range_m, e.radial_velocity_mps, e.sin_angle, e.range_sigma_m)
                + (e.velocity_sigma_mps, e.sin_angle_sigma)
                for e in usable
            ]
        )
        z = rows[:, :3]
        sig = np.maximum(rows[:, 3:], SIGMA_FLOOR)
        nodes = [self._nodes[e.node] for e in usable]
        bores = [float(e.pointing_rad) for e in usable]
        # gate each node's measurement (innovation covariance per node, batched)
        hx, h = stacked_measurement(x_pred.tolist(), nodes, bores)
        hk = h.reshape(-1, 3, 4)
        sk = hk @ p_pred @ hk.transpose(0, 2, 1) + np.einsum("ki,ij->kij", sig**2, _identity(3))
        innov = z - hx.reshape(-1, 3)
        chi2 = np.einsum("ki,ki->k", innov, _solve(sk, innov[:, :, None])[:, :, 0])
        keep = chi2 <= GATE_CHI2
        count = int(np.count_nonzero(keep))
        if not count:
            return 0
        if count < len(usable):
            kept = keep.tolist()
            nodes = [n for n, k in zip(nodes, kept, strict=True) if k]
            bores = [b for b, k in zip(bores, kept, strict=True) if k]
            hx, h = hx.reshape(-1, 3)[keep].ravel(), hk[keep].reshape(-1, 4)
            z, sig = z[keep], sig[keep]
        self.x, self.P = _iterated_update(x_pred, p_pred, z, sig, (hx, h), nodes, bores)
        return count

    @property
    def state(self) -> np.ndarray:
        return self.x.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.P.copy()

    def reset_to(self, state: np.ndarray, sigma: np.ndarray) -> None:
        """Restart the filter at ``state`` [x, y, vx, vy] with independent errors ``sigma``
        (the epoch stays where it is)."""
        self.x = np.asarray(state, dtype=float).copy()
        self.P = np.diag(np.asarray(sigma, dtype=float) ** 2)


def _iterated_update(
    x_pred: np.ndarray,
    p_pred: np.ndarray,
    z: np.ndarray,
    sig: np.ndarray,
    at_pred: tuple[np.ndarray, np.ndarray],
    nodes: list[list[float]],
    bores: list[float],
) -> tuple[np.ndarray, np.ndarray]:
    """The iterated EKF update of (``x_pred``, ``p_pred``) with the gated measurements ``z``
    (k, 3) of sigmas ``sig`` from ``nodes`` / ``bores``; ``at_pred`` is their (h(x), H) at
    ``x_pred``, the first Gauss-Newton point. Returns the updated (x, P).

    Whitened: every measurement divided by its sigma, so R = I and the innovation
    covariance H P H' + I stays well conditioned even when metres of coasting uncertainty
    meet micro-radian angles (the update itself is unchanged). Gauss-Newton until a step is
    below the tolerance (the relinearisation a final pass would add is below it); the
    update linearised at the last point moves x_pred to exactly that step's result, and its
    covariance is filterpy's EKF update (Joseph form, R = I) written out with the gain
    already at hand."""
    sigma = sig.ravel()
    sigma_col = sigma[:, None]
    z_all = z.ravel() / sigma
    eye = _identity(len(z_all))
    x_i = x_pred
    hx, h = at_pred
    for i in range(IEKF_ITERATIONS):
        if i:
            hx, h = stacked_measurement(x_i.tolist(), nodes, bores)
        h_i = h / sigma_col
        pred_i = hx / sigma + h_i @ (x_pred - x_i)  # predicted at x_pred, linear about x_i
        ph = p_pred @ h_i.T
        gain = _solve(h_i @ ph + eye, ph.T).T  # P H' S^-1 (S is symmetric)
        x_next = x_pred + gain @ (z_all - pred_i)
        if np.abs(x_next - x_i).max() < IEKF_TOLERANCE:
            break
        x_i = x_next
    i_kh = _identity(4) - gain @ h_i
    return x_next, i_kh @ p_pred @ i_kh.T + gain @ gain.T
