import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from crn_hil.cli.main import cli
from crn_hil.errors import CrnHilError
from crn_hil.study.recipe import load_study

REPO = Path(__file__).resolve().parent.parent


def test_paper_recipe_loads():
    study = load_study(REPO / "replays" / "paper.toml")
    assert study.trials == 30 and study.scenario.run.frames == 700
    assert set(study.policies) == {"oracle", "c-etc", "c-etp", "h-etp", "etp", "mc", "random"}
    d = study.to_dict()
    assert d["params"]["h-etp"]["feedback_period"] == 1
    assert d["params"]["mc"]["t0"] == 0
    assert load_study(REPO / "replays" / "no-ordering.toml").scenario.interference.ordering is False


@pytest.mark.parametrize(
    "text, words",
    [
        ('scenario = "quick"\npolicies = ["nope"]\n', ["unknown policy", "nope"]),
        ('scenario = "quick"\npolicies = ["c-etc"]\ntrials = 0\n', ["trials", "whole number"]),
        ('scenario = "quick"\npolicies = ["c-etc"]\nbogus = 1\n', ["unknown key", "bogus"]),
        ('policies = ["c-etc"]\n', ["scenario"]),
        (
            'scenario = "quick"\npolicies = ["c-etc"]\n[params.h-etp]\nfeedback_period = 2\n',
            ["params.h-etp", "not in `policies`"],
        ),
        (
            'scenario = "quick"\npolicies = ["h-etp"]\n[params.h-etp]\nperiod = 2\n',
            ["no parameter", "period"],
        ),
        ('scenario = "nowhere"\npolicies = ["c-etc"]\n', ["neither a file nor a profile"]),
        ("scenario = [", ["not valid TOML"]),
    ],
)
def test_bad_study_files_name_the_problem(tmp_path, text, words):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(CrnHilError) as err:
        load_study(p)
    for w in words:
        assert w in str(err.value)


def test_simulate_study_prints_table_and_writes_summary(tmp_path):
    p = tmp_path / "small.toml"
    p.write_text(
        'scenario = "quick"\npolicies = ["c-etp", "h-etp"]\ntrials = 1\nseed = 3\nframes = 30\n'
        'summary_json = "ignored.json"\n[params.h-etp]\nfeedback_period = 2\n'
    )
    out = tmp_path / "sum.json"
    res = CliRunner().invoke(
        cli,
        [
            "simulate",
            "--study",
            str(p),
            "--param",
            "h-etp.feedback_period=3",
            "--quiet",
            "--summary-json",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    for word in ("c-etp", "h-etp", "F_a(K)", "err_p90_m", "conv_frame_med", "regret_frac_med"):
        assert word in res.output
    data = json.loads(out.read_text())
    assert data["study"]["params"]["h-etp"]["feedback_period"] == 3  # command line wins
    assert data["study"]["seed"] == 3 and data["study"]["frames"] == 30
    assert all("convergence_frame" in r for r in data["runs"])
    assert {r["params"]["feedback_period"] for r in data["runs"] if r["policy"] == "h-etp"} == {3}


def test_study_refuses_conflicting_options(tmp_path):
    res = CliRunner().invoke(
        cli, ["simulate", "--study", str(REPO / "replays" / "paper.toml"), "--policy", "mc"]
    )
    assert res.exit_code == 2 and res.output.startswith("error: ")


def test_regret_fraction_is_share_of_optimal_utility():
    from crn_hil.study.tables import regret_fraction

    run = {"sinr_true_db": [[10.0, 0.0], [10.0, 0.0]], "regret": [0.0, 11.0]}
    assert regret_fraction(run) == pytest.approx(11.0 / 33.0)


def test_study_rows_show_commit_and_both_convergence_frames():
    from crn_hil.study.tables import study_headers, study_rows

    def run(policy, commit, conv, conv_1db):
        return {
            "policy": policy, "regret": [1.0, 0.0], "cumulative_regret": [1.0, 1.0],
            "sinr_true_db": [[0.0], [0.0]], "feedback_avg": [0.0, 0.0],
            "position_error_m": [1.0, 2.0], "collisions": [0, 0], "commit_frame": commit,
            "convergence_frame": conv, "convergence_frame_1db": conv_1db,
        }  # fmt: skip

    runs = [run("c-etc", 24, None, 30), run("c-etc", 40, 500, 60), run("c-etc", 100, None, None),
            run("mc", None, None, None), {k: v for k, v in run("mc", 0, 0, 0).items()
                                          if "frame" not in k}]  # fmt: skip
    heads = study_headers()
    rows = {r[0]: dict(zip(heads, r, strict=True)) for r in study_rows(runs)}
    cetc = rows["c-etc"]
    assert (cetc["commit_frame_med"], cetc["committed"]) == (40, "3/3")
    assert (cetc["conv_frame_med"], cetc["converged"]) == (500, "1/3")
    assert (cetc["conv_1db_med"], cetc["converged_1db"]) == (45, "2/3")
    # a policy without a commit, and a summary written before the keys existed
    mc = rows["mc"]
    assert (mc["commit_frame_med"], mc["committed"], mc["converged_1db"]) == (None, "0/2", "0/2")
