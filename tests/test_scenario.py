import pytest

from crn_hil.errors import ScenarioError
from crn_hil.scenario import Scenario, scenario_from_dict
from crn_hil.scenario_files import load_scenario, scenario_to_toml


def test_profiles_load_and_default_is_the_paper():
    paper = load_scenario("paper")
    assert paper.to_dict() | {"name": "default"} == Scenario().to_dict()
    assert paper.frame_s == pytest.approx(52.4288e-3)
    assert load_scenario("no-ordering").interference.ordering is False
    assert load_scenario("quick").network.nodes == 3


def test_resolved_scenario_round_trips_through_toml(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(scenario_to_toml(load_scenario("quick")))
    assert load_scenario(p).to_dict() == load_scenario("quick").to_dict()


@pytest.mark.parametrize(
    "data, words",
    [
        ({"network": {"nodes": 9}}, ["nodes = 9", "count = 8"]),
        ({"radar": {"tx_power_dbw": -100}}, ["tx_power_dbw", "-100", "allowed"]),
        ({"run": {"frames": 0}}, ["frames", "0", "allowed 1"]),
        ({"network": {"nodez": 3}}, ["unknown key", "nodez"]),
        ({"bogus": {}}, ["unknown section", "bogus"]),
        ({"interference": {"ordering": "yes"}}, ["ordering", "true or false"]),
        ({"network": {"nodes": 2.5}}, ["whole number"]),
        ({"radar": {"dwell_pulses": 1024}}, ["dwell_pulses", "frame_pulses"]),
    ],
)
def test_invalid_fields_name_the_problem(data, words):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    for w in words:
        assert w in str(err.value)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioError, match="neither a file nor a profile"):
        load_scenario("no-such-profile")
    bad = tmp_path / "bad.toml"
    bad.write_text("[network\nnodes=")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
