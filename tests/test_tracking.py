"""The EKF: the angle model (the sine of the bearing off each node's beam pointing), predict
and the update's solve bit for bit against filterpy and numpy, and what tracking imports."""

import math
import subprocess
import sys

import numpy as np
import pytest

from crn_hil.messages import NodeEstimate
from crn_hil.tracking import tracker
from crn_hil.tracking.tracker import Tracker

NODE = np.array([[0.0, 0.0]])
TRUTH = np.array([5000.0, 0.0, 0.0, 100.0])  # 5 km east, flying north


def _estimate(sin_angle: float, pointing_rad: float, sigma_u: float = 1e-3) -> NodeEstimate:
    return NodeEstimate(
        frame=0, node=0, channel=0, detected=True, collided=False,
        range_m=5000.0, radial_velocity_mps=0.0, sin_angle=sin_angle, sinr_db=0.0,
        post_sinr_db=20.0, range_sigma_m=0.5, velocity_sigma_mps=0.5,
        sin_angle_sigma=sigma_u, noise_power_w=1e-12, sensed_power_w=(1e-12,),
        pointing_rad=pointing_rad,
    )  # fmt: skip


def _tracker(prior_y_m: float) -> Tracker:
    prior = TRUTH + np.array([0.0, prior_y_m, 0.0, 0.0])
    t = Tracker(NODE, prior, np.array([50.0, 50.0, 5.0, 5.0]), 0.05, 0.5)
    t.predict()
    return t


def test_angle_off_the_beam_pointing_corrects_cross_range():
    """The node's beam points 0.01 rad north of the target's true bearing at mid-frame 0
    (t = 25 ms, y = 2.5 m), so it measures u = sin(-0.01); fused with that pointing it pulls
    a 30 m cross-range prior error in to a few metres (sigma_u 1e-3 is 5 m at 5 km)."""
    y_true = 100.0 * 0.025
    bearing = math.atan2(y_true, 5000.0)
    t = _tracker(30.0)
    y_before = t.state[1]
    assert t.update([_estimate(math.sin(-0.01), bearing + 0.01)]) == 1
    assert abs(t.state[1] - y_true) < abs(y_before - y_true) / 5


def test_the_angle_is_read_against_the_estimates_own_pointing():
    """The same sin angle measured off two beams 0.02 rad apart puts the target 100 m
    apart in cross-range (5 km x 0.02): the update reads the reference from the estimate."""
    bearing = math.atan2(100.0 * 0.025, 5000.0)
    a, b = _tracker(0.0), _tracker(0.0)
    assert a.update([_estimate(0.0, bearing)]) == 1
    assert b.update([_estimate(0.0, bearing + 0.02)]) == 1
    assert abs((b.state[1] - a.state[1]) - 5000.0 * math.tan(0.02)) < 10.0


def test_predict_is_filterpys_bit_for_bit():
    """Tracker.predict does filterpy's ExtendedKalmanFilter.predict arithmetic (B = 0):
    stepped side by side from random states and covariances with random F and Q, and from
    the first (half-frame) and later frames of cv_matrices, x and P agree bit for bit,
    including a state of signed zeros (filterpy's + B u turns -0.0 into 0.0)."""
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(7)
    t = Tracker(NODE, TRUTH, np.ones(4), 0.05, 0.5)
    kf = ExtendedKalmanFilter(dim_x=4, dim_z=3)
    for k in range(200):
        x = rng.normal(0.0, 10.0 ** rng.uniform(-3, 4), 4)
        if k == 0:
            x = np.array([-0.0, 0.0, -0.0, -0.0])
        a = rng.normal(size=(4, 4))
        p = a @ a.T * 10.0 ** rng.uniform(-6, 4)
        if k % 3 == 0:
            t._first = k == 0
            f, q = tracker.cv_matrices(0.025 if k == 0 else 0.05, 0.5)
            t._frame_fq = tracker.cv_matrices(0.05, 0.5)
        else:
            f, q = rng.normal(size=(4, 4)), rng.normal(size=(4, 4))
            t._first, t._frame_fq = False, (f, q)
        t.x, t.P = x.copy(), p.copy()
        kf.x, kf.P, kf.F, kf.Q = x.copy(), p.copy(), f, q
        t.predict()
        kf.predict()
        assert np.array_equal(t.x, kf.x) and np.array_equal(t.P, kf.P)
        assert t.x.tobytes() == kf.x.tobytes() and t.P.tobytes() == kf.P.tobytes()


def test_the_updates_solve_is_numpys_bit_for_bit():
    """tracker._solve is np.linalg.solve's gufunc called directly: on the shapes the update
    solves (a stack of 3 x 3 gates against (3, 1); an n x n innovation covariance against
    a transposed (n, 4) view) the results are the same bytes, and a singular matrix raises
    LinAlgError as numpy's does."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        k = int(rng.integers(1, 6))
        a = rng.normal(size=(k, 3, 3)) * 10.0 ** rng.uniform(-6, 6)
        gates = a @ a.transpose(0, 2, 1) + np.eye(3)
        b = rng.normal(size=(k, 3, 1))
        assert tracker._solve(gates, b).tobytes() == np.linalg.solve(gates, b).tobytes()
        h = rng.normal(size=(3 * k, 4)) * 10.0 ** rng.uniform(-3, 3)
        ph = np.diag(rng.uniform(0.1, 100.0, 4)) @ h.T
        s = h @ ph + np.eye(3 * k)
        assert tracker._solve(s, ph.T).tobytes() == np.linalg.solve(s, ph.T).tobytes()
    with pytest.raises(np.linalg.LinAlgError, match="Singular matrix"):
        tracker._solve(np.zeros((1, 3, 3)), np.ones((1, 3, 1)))


def test_tracking_imports_neither_filterpy_nor_scipy_stats():
    """filterpy is the reference of predict, not a run-time import: a fresh interpreter
    that steps a Tracker and a LocalTrack, and imports the run summary and metrics, has
    imported neither filterpy nor scipy.stats (about 0.4 s of a command's start-up)."""
    probe = (
        "import sys, numpy as np\n"
        "import crn_hil.run.summary, crn_hil.run.metrics, crn_hil.tracking.local\n"
        "from crn_hil.tracking.tracker import Tracker\n"
        "t = Tracker(np.zeros((1, 2)), np.array([5e3, 0, 0, 100.0]), np.ones(4), 0.05, 0.5)\n"
        "t.predict()\n"
        "print(sorted(n for n in ('filterpy', 'scipy.stats') if n in sys.modules))\n"
    )
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"
