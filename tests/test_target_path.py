"""The target's path (constant velocity, waypoints, loops), its scenario fields and checks,
the SINR reference of the calibration, and what the tracker makes of a manoeuvre."""

import math

import numpy as np
import pytest

from crn_hil.errors import ScenarioError
from crn_hil.rf.emulator import Emulator
from crn_hil.rf.geometry import Geometry, make_geometry
from crn_hil.rf.interference import SynthesizedInterference, true_echo_power
from crn_hil.rf.radar_equation import processing_gain
from crn_hil.run.engine import run_trial
from crn_hil.scenario import scenario_from_dict
from crn_hil.scenario_files import load_scenario, scenario_to_toml
from crn_hil.trajectory import PathError, TargetPath

SQUARE = [[1500.0, 1500.0], [8500.0, 1500.0], [8500.0, 8500.0], [1500.0, 8500.0]]


def _sampled(path: TargetPath, end_s: float, step_s: float = 1e-3):
    t = np.arange(0.0, end_s, step_s)
    return t, path.position(t), path.velocity(t)


def test_constant_velocity_is_start_plus_t_v():
    path = TargetPath((10.0, -5.0), (3.0, 4.0))
    t = np.array([0.0, 1.5, 100.0])
    assert np.array_equal(path.position(t), np.array([[10, -5], [14.5, 1], [310, 395]]))
    assert np.array_equal(path.velocity(2.0), np.array([3.0, 4.0]))


@pytest.mark.parametrize("loop", [False, True])
def test_waypoint_path_is_smooth_at_constant_speed_and_bounded_acceleration(loop):
    path = TargetPath((0.0, 0.0), (141.42, 141.42), SQUARE, 15.0, loop)
    t, pos, vel = _sampled(path, 300.0)
    speed = np.hypot(*vel.T)
    assert np.allclose(speed, path.speed_mps)
    step = np.hypot(*np.diff(pos, axis=0).T)
    assert step.max() <= path.speed_mps * 1e-3 * (1 + 1e-9)  # no jump anywhere
    # the velocity is the derivative of the position (to a_max x step where a turn begins)
    assert np.allclose(np.diff(pos, axis=0) / 1e-3, 0.5 * (vel[1:] + vel[:-1]), atol=0.02)
    accel = np.hypot(*(np.diff(vel, axis=0) / 1e-3).T)
    assert accel.max() == pytest.approx(15.0, rel=1e-6)  # the turns, and nothing harder
    assert 0.1 < np.mean(accel > 1.0) < 0.9  # it does turn, and flies straight in between


def test_loop_laps_repeat_exactly_and_stay_over_the_area():
    path = TargetPath((0.0, 0.0), (141.42, 141.42), SQUARE, 15.0, loop=True)
    assert math.isfinite(path.lap_s) and path.lap_start_s > 0
    t = path.lap_start_s + np.linspace(0.0, path.lap_s, 1000)
    for laps in (1, 7, 40):
        assert np.allclose(path.position(t + laps * path.lap_s), path.position(t), atol=1e-6)
    _, pos, _ = _sampled(path, 3 * path.lap_s, 0.05)
    assert pos.min() >= 0.0 and pos.max() <= 8500.0


def test_without_loop_the_target_flies_on_along_the_last_leg():
    path = TargetPath((0.0, 0.0), (200.0, 0.0), [[3000.0, 0.0], [6000.0, 3000.0]], 20.0)
    far = path.position(1000.0)
    heading = math.atan2(*(path.velocity(1000.0)[::-1]))
    assert heading == pytest.approx(math.pi / 4)
    # on the line through the last waypoint along the last leg
    d = far - np.array([6000.0, 3000.0])
    assert d[0] == pytest.approx(d[1], rel=1e-9) and d[0] > 0


@pytest.mark.parametrize(
    "waypoints, accel, words",
    [
        ([[1500.0, 1500.0], [3500.0, 1500.0], [3500.0, 3500.0]], 20.0, "too short"),
        ([[1000.0, 0.0], [0.0, 0.0]], 20.0, "reverses"),
        ([[0.0, 0.0]], 20.0, "coincide"),
    ],
)
def test_unflyable_waypoints_are_refused(waypoints, accel, words):
    with pytest.raises(PathError, match=words):
        TargetPath((0.0, 0.0), (200.0, 0.0), waypoints, accel)
    data = {"target": {"motion": "waypoints", "waypoints_m": waypoints, "turn_accel_mps2": accel}}
    with pytest.raises(ScenarioError, match=r"\[target\] waypoints_m cannot be flown"):
        scenario_from_dict(data)


@pytest.mark.parametrize(
    "data, words",
    [
        ({"target": {"motion": "zigzag"}}, ['"constant-velocity" or "waypoints"']),
        ({"interference": {"sinr_reference": "peak"}}, ['"detector" or "per-sample"']),
        ({"target": {"motion": "waypoints"}}, ["needs waypoints_m"]),
        ({"target": {"waypoints_m": [[1.0, 2.0, 3.0]]}}, ["not an [x, y] pair"]),
        ({"target": {"waypoints_m": 5}}, ["list of [x, y] pairs"]),
        ({"target": {"speed_mps": 400.0}}, ["unambiguous radial speed", "fold"]),
        ({"run": {"frames": 3500}}, ["36.70 km", "15.20 km", "fold into a wrong range"]),
    ],
)
def test_scenario_fields_of_the_path_are_checked(data, words):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    for w in words:
        assert w in str(err.value)


def test_longer_run_is_checked_again():
    paper = load_scenario("paper")
    assert paper.with_frames(1400).run.frames == 1400  # 14.7 km from the far corner: fine
    with pytest.raises(ScenarioError, match="beyond the 15.20 km"):
        paper.with_frames(1500)
    assert load_scenario("loop").with_frames(100_000).run.frames == 100_000


@pytest.mark.parametrize("profile", ["manoeuvre", "loop", "high-snr", "paper"])
def test_profiles_round_trip_through_toml(tmp_path, profile):
    s = load_scenario(profile)
    p = tmp_path / "s.toml"
    p.write_text(scenario_to_toml(s))
    assert scenario_from_dict(__import__("tomllib").loads(p.read_text()), s.name) == s


def test_geometry_rebuilds_the_path_from_its_fields():
    s = load_scenario("manoeuvre")
    geo = make_geometry(s, 4)
    again = Geometry(
        nodes_m=geo.nodes_m,
        boresight_rad=geo.boresight_rad,
        target_start_m=geo.target_start_m,
        target_velocity_mps=geo.target_velocity_mps,
        motion=geo.motion,
        waypoints_m=geo.waypoints_m,
        turn_accel_mps2=geo.turn_accel_mps2,
        loop=geo.loop,
    )
    t = np.linspace(0, s.run.frames * s.frame_s, 501)
    assert np.array_equal(again.target_at(t), s.target_path().position(t))
    # the recorded initial velocity is the true one (along the first leg)
    assert np.allclose(geo.target_velocity_mps, geo.velocity_at(0.0))
    assert geo.target_velocity_mps[0] == pytest.approx(geo.target_velocity_mps[1])


@pytest.mark.parametrize("reference", ["detector", "per-sample"])
def test_calibration_reads_the_median_where_the_reference_says(reference):
    s = scenario_from_dict({"interference": {"sinr_reference": reference, "median_sinr_db": 9.0}})
    geo = make_geometry(s, 2)
    src = SynthesizedInterference(s, 2, geo)
    echo = true_echo_power(s, geo, s.interference.calibration_frames)
    gamma = echo / (src.levels_w.T[:, None, :] * src.node_gain[None] + s.noise_power_w)
    gain = processing_gain(s) if reference == "detector" else 1.0
    assert 10 * np.log10(np.median(gamma * gain)) == pytest.approx(9.0, abs=1e-4)


def test_hand_built_geometry_beyond_range_is_refused():
    s = load_scenario("quick").with_frames(5)
    geo = make_geometry(s, 0)
    far = Geometry(geo.nodes_m, geo.boresight_rad, np.array([30e3, 30e3]), np.zeros(2))
    emu = Emulator(s, 0, far, SynthesizedInterference(s, 0, geo))
    with pytest.raises(ScenarioError, match="beyond the 15.20 km"):
        emu.step(0, [0, 1, 2], [0, 0, 0], [0.0, 0.0, 0.0])


def test_a_geometry_without_the_scenarios_waypoints_is_refused():
    """A geometry read back without its waypoints would fly the target straight on."""
    s = load_scenario("manoeuvre")
    geo = make_geometry(s, 1)
    straight = Geometry(geo.nodes_m, geo.boresight_rad, geo.target_start_m, geo.target_velocity_mps)
    with pytest.raises(ScenarioError, match='motion = "constant-velocity"'):
        Emulator(s, 1, straight, SynthesizedInterference(s, 1, geo))


def test_truth_follows_the_turns_and_the_track_keeps_up():
    """On the manoeuvre profile the emulator's truth velocity turns with the path, and the
    CC, with the manoeuvre allowance as its process noise, tracks the oracle's detections
    through the turns to within metres."""
    s = load_scenario("manoeuvre").with_frames(600)
    headings, errors = [], []

    class Obs:
        def on_frame(self, rec):
            v = rec.emulated.truth.target_velocity_mps
            headings.append(math.atan2(v[1], v[0]))
            errors.append(rec.metrics["position_error_m"])

    run_trial(s, "oracle", seed=3, observer=Obs())
    turned = np.degrees(np.ptp(np.unwrap(headings)))
    assert turned > 60  # the first two corners fall inside 600 frames
    assert np.mean(errors[50:]) < 10.0
