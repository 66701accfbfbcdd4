"""crn-hil report: figures and tables from summaries and from a recipe; bad inputs."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from click.testing import CliRunner
from scipy import stats

from crn_hil.cli.main import cli
from crn_hil.dsp.detection_roc import measure_roc
from crn_hil.run.simulation import simulate_trials
from crn_hil.run.summary import build_summary, write_summary
from crn_hil.scenario_files import load_scenario
from crn_hil.study import plots
from crn_hil.study.report import FIGURES
from crn_hil.study.stats import (
    RESAMPLES,
    bootstrap_band,
    bootstrap_value,
    ecdf_band,
    quartile_band,
    resample_counts,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FRAMES = 30
SETTLE = 10


@pytest.fixture(scope="module")
def summaries(tmp_path_factory):
    """A tiny study (quick, 30 frames, 2 trials, 4 policies + an H-ETP variant) and a tiny
    no-ordering study, as summary JSON files."""
    d = tmp_path_factory.mktemp("summaries")
    quick = load_scenario("quick").with_frames(FRAMES)
    pols = ["h-etp", "c-etp", "random", "oracle"]
    main = simulate_trials(quick, pols, 2, 0)
    variant = simulate_trials(quick, ["h-etp"], 2, 0, {"h-etp": {"feedback_period": 5}})
    write_summary(d / "main.json", build_summary(quick, 0, main))
    write_summary(d / "variant.json", build_summary(quick, 0, variant))
    no_ord = load_scenario("no-ordering").with_frames(FRAMES)
    write_summary(
        d / "no-ordering.json", build_summary(no_ord, 0, simulate_trials(no_ord, pols, 1, 0))
    )
    return d


def _report(args):
    return CliRunner().invoke(cli, ["report", *args], catch_exceptions=False)


def _md_rows(text: str, section: str) -> dict[str, dict[str, str]]:
    """The markdown table after the heading starting with ``section``: policy -> column."""
    block = text.split(f"### {section}", 1)[1].split("###", 1)[0]
    lines = [ln for ln in block.splitlines() if ln.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = {}
    for ln in lines[2:]:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        rows[cells[0]] = dict(zip(head, cells, strict=True))
    return rows


def _close(cell: str, value: float) -> bool:
    """Equal to the 6 significant digits the markdown table prints."""
    return float(cell) == pytest.approx(value, rel=1e-5, abs=1e-12)


def test_report_from_summaries(summaries, tmp_path):
    out = tmp_path / "fig"
    files = [str(summaries / n) for n in ("main.json", "variant.json", "no-ordering.json")]
    res = _report([*files, "--out", str(out), "--settle-frame", str(SETTLE),
                   "--detection-blocks", "8", "--quiet"])  # fmt: skip
    assert res.exit_code == 0, res.output
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name
    md = (out / "table.md").read_text()
    runs = json.loads((summaries / "main.json").read_text())["runs"]
    variant = json.loads((summaries / "variant.json").read_text())["runs"]
    rows = _md_rows(md, "study")
    assert set(rows) == {"h-etp", "c-etp", "random", "oracle", "h-etp (F=5)"}
    for label, rs in [(p, [r for r in runs if r["policy"] == p]) for p in ("h-etp", "c-etp",
                      "random")] + [("h-etp (F=5)", variant)]:  # fmt: skip
        row = rows[label]
        assert row["trials"] == str(len(rs)) == "2"
        assert _close(row["cum_regret(K)"], np.mean([r["cumulative_regret"][-1] for r in rs]))
        assert _close(row["regret/frame"], np.mean([v for r in rs for v in r["regret"]]))
        assert _close(row["F_a(K)"], np.mean([r["feedback_avg"][-1] for r in rs]))
        errs = [v for r in rs for v in r["position_error_m"]]
        late = [v for r in rs for v in r["position_error_m"][SETTLE:]]
        assert _close(row["err_p50_m"], np.median(errs))
        assert _close(row[f"err_p90_m(k>={SETTLE})"], np.percentile(late, 90))
    trade = _md_rows(md, "feedback-performance trade-off")
    for label, rs in [("c-etp", [r for r in runs if r["policy"] == "c-etp"]),
                      ("h-etp (F=5)", variant)]:  # fmt: skip
        per_trial = [np.mean(r["position_error_m"][SETTLE:]) for r in rs]
        assert _close(trade[label]["err_mean_m(k>=settle)"], np.mean(per_trial))
        # paired against the oracle on the same seed: geometric mean of the ratios
        oracle = {r["seed"]: np.mean(r["position_error_m"][SETTLE:]) for r in runs
                  if r["policy"] == "oracle"}  # fmt: skip
        ratios = [m / oracle[r["seed"]] for m, r in zip(per_trial, rs, strict=True)]
        cols = [trade[label][f"err/oracle_gmean(k>=settle){end}"] for end in ("", "_lo95",
                "_hi95")]  # fmt: skip
        assert _close(cols[0], float(np.exp(np.mean(np.log(ratios)))))
        assert 0 < float(cols[1]) <= float(cols[0]) <= float(cols[2])
        assert min(ratios) <= float(cols[1]) * (1 + 1e-5) and float(cols[2]) <= max(ratios) * (
            1 + 1e-5
        )
    assert trade["oracle"]["err/oracle_gmean(k>=settle)"] == "1"
    assert {"h-etp", "h-etp (F=5)", "c-etp", "random"} <= set(trade)
    # the CSV holds the same numbers as the markdown
    csv_lines = (out / "table.csv").read_text().splitlines()
    hetp = next(ln for ln in csv_lines if ln.startswith("study,h-etp,"))
    assert _close(hetp.split(",")[4], float(rows["h-etp"]["cum_regret(K)"]))
    assert "no ordering" in md
    index = (out / "report.md").read_text()
    captions = dict(re.findall(r"^\* `(\S+\.png)`: (.*)$", index, flags=re.M))
    assert set(captions) == set(FIGURES)
    assert "geometric mean over trials" in captions["error.png"]
    assert "median over trials" in captions["regret.png"]
    for name in ("regret.png", "error.png", "ecdf.png", "feedback.png"):
        assert "(2 trials per curve, 30 frames)" in captions[name], name
    assert "2 trials per point" in captions["tradeoff.png"]
    assert "1 trial per curve" in captions["no_ordering_ecdf.png"]


def test_detection_statistic_matches_node_processing():
    """The swept CFAR statistic reproduces NodeProcessor.process's own decision on every
    block, and the measured curves are monotone (Pd and Pfa fall as the threshold rises)."""
    roc = measure_roc(load_scenario("quick").with_frames(FRAMES), 0, blocks=6)
    assert len(roc["cases"]) == 4
    for case in roc["cases"]:
        assert case["processor_agrees"] == 1.0
        assert np.all(np.diff(case["pd"]) <= 0) and np.all(np.diff(case["pfa"]) <= 0)
        assert 0 < case["pfa"][0] <= 1
    best = roc["cases"][2]
    assert best["case"] == "best" and best["sinr_db"] >= roc["cases"][0]["sinr_db"]


RECIPE = """
scenario = "quick"
policies = ["h-etp", "random"]
trials = 2
seed = 3
frames = 25
recordings = "recs"
record_policy = "h-etp"
settle_frame = 10
workers = 1
[tradeoff]
values = [1, 4]
trials = 1
[long_run]
policies = ["mc"]
frames = 30
trials = 1
[detection]
blocks = 4
"""


def test_report_recipe_records_then_reuses(tmp_path):
    recipe = tmp_path / "study.toml"
    recipe.write_text(RECIPE)
    res = _report([str(recipe), "--out", str(tmp_path / "a"), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "2 recorded now, 0 reused" in res.output
    assert sorted(p.name for p in (tmp_path / "recs").iterdir()) == [
        "trial-000.mcap",
        "trial-001.mcap",
    ]
    res2 = _report([str(recipe), "--out", str(tmp_path / "b"), "--quiet"])
    assert res2.exit_code == 0, res2.output
    assert "0 recorded now, 2 reused" in res2.output
    for name in ("study-summary.json", "tradeoff-summary.json", "long-run-summary.json"):
        a = (tmp_path / "a" / "summaries" / name).read_bytes()
        assert a == (tmp_path / "b" / "summaries" / name).read_bytes(), name
    study = json.loads((tmp_path / "a" / "summaries" / "study-summary.json").read_text())
    assert [(r["policy"], r["trial"], r["seed"]) for r in study["runs"]] == [
        ("h-etp", 0, 3), ("random", 0, 3), ("h-etp", 1, 4), ("random", 1, 4)
    ]  # fmt: skip
    trade = json.loads((tmp_path / "a" / "summaries" / "tradeoff-summary.json").read_text())
    assert [r["params"]["feedback_period"] for r in trade["runs"]] == [4]
    for name in ("regret.png", "tradeoff.png", "detection.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def _one_line_error(res) -> str:
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


def test_report_bad_inputs(summaries, tmp_path):
    out = tmp_path / "out"
    msg = _one_line_error(_report([str(tmp_path / "missing.json"), "--out", str(out)]))
    assert "missing.json" in msg and "no such file" in msg
    other = tmp_path / "other.json"
    other.write_text('{"format": "something-else", "runs": []}')
    assert "not a crn-hil summary" in _one_line_error(_report([str(other), "--out", str(out)]))
    junk = tmp_path / "junk.json"
    junk.write_bytes(b"\x89MCAP0\r\n not json")
    assert "is not JSON" in _one_line_error(_report([str(junk), "--out", str(out)]))
    bad = tmp_path / "bad.toml"
    bad.write_text(RECIPE + "colour = 'red'\n")
    msg = _one_line_error(_report([str(bad), "--out", str(out)]))
    assert re.search(r"unknown key 'colour'", msg)
    bad.write_text(RECIPE.replace("values = [1, 4]", "values = [1, 4]\nperiod = 3"))
    assert "unknown key 'period' in [tradeoff]" in _one_line_error(
        _report([str(bad), "--out", str(out)])
    )
    mixed = [str(bad), str(summaries / "main.json"), "--out", str(out)]
    assert "not both" in _one_line_error(_report(mixed))
    assert not out.exists()  # nothing written on bad input


# -- bands ---------------------------------------------------------------------------------
def _skewed(trials: int, frames: int = 40) -> np.ndarray:
    """Positive, heavy-tailed per-frame values: log-normal, one trial 1000x the others (a
    close approach); a Student-t band of its mean reaches far below zero."""
    rng = np.random.default_rng(trials)
    a = rng.lognormal(mean=-5.0, sigma=1.0, size=(trials, frames))
    a[-1] *= 1000.0
    return a


@pytest.mark.parametrize("trials", [2, 3, 4, 30])
def test_bands_of_positive_quantities_stay_positive(trials):
    a = _skewed(trials)
    t_low = a.mean(0) - stats.t.ppf(0.975, trials - 1) * a.std(0, ddof=1) / np.sqrt(trials)
    assert np.any(t_low < 0)  # what the old band drew: the test data is a hard case
    floor, top = a.min(axis=0) * (1 - 1e-12), a.max(axis=0) * (1 + 1e-12)  # exp(log(x))
    for band in (bootstrap_band(a), bootstrap_band(a, geometric=True), quartile_band(a)):
        assert np.all(band.low > 0) and np.all(band.low >= floor)  # the log axis' floor
        assert np.all(band.high <= top)
        assert np.all(band.low <= band.centre) and np.all(band.centre <= band.high)
        assert np.all(band.trials == trials)
    geo = bootstrap_band(a, geometric=True)
    assert np.allclose(geo.centre, np.exp(np.log(a).mean(axis=0)))
    with pytest.raises(ValueError, match="positive"):
        bootstrap_band(np.array([[1.0, 0.0]]), geometric=True)


def test_bootstrap_interval_is_a_confidence_interval():
    """With many well-behaved trials the bootstrap interval of the mean is close to the
    Student-t interval, and NaN entries (no estimate) drop out per frame."""
    a = np.random.default_rng(7).normal(10.0, 2.0, size=(200, 3))
    band = bootstrap_band(a)
    half = stats.t.ppf(0.975, 199) * a.std(axis=0, ddof=1) / np.sqrt(200)
    assert np.allclose(band.centre, a.mean(axis=0))
    assert np.allclose(band.high - band.low, 2 * half, rtol=0.15)
    a[:100, 0] = np.nan
    band = bootstrap_band(a)
    assert band.trials.tolist() == [100, 200, 200]
    assert band.centre[0] == pytest.approx(np.nanmean(a[:, 0]))


def test_bands_collapse_with_one_trial():
    one = _skewed(1)
    for band in (bootstrap_band(one), bootstrap_band(one, geometric=True), quartile_band(one)):
        assert np.allclose(band.low, one[0]) and np.allclose(band.high, one[0])
        assert np.allclose(band.centre, one[0])
    assert bootstrap_value([3.5]) == (3.5, 3.5, 3.5)
    for same in ([0.184285714] * 10, [0.412857143] * 10, [0.1] * 30):  # sums round
        for geometric in (False, True):
            centre, lo, hi = bootstrap_value(same, geometric=geometric)
            assert lo <= centre <= hi and hi - lo < 1e-12
    assert all(np.isnan(bootstrap_value([np.nan, np.nan])))
    grid = np.geomspace(one.min(), one.max(), 50)
    lo, hi = ecdf_band([one[0]], grid)
    exact = np.searchsorted(np.sort(one[0]), grid, side="right") / one.shape[1]
    assert np.array_equal(lo, exact) and np.array_equal(hi, exact)


def test_bootstrap_is_deterministic():
    a = _skewed(5)
    first = bootstrap_band(a, geometric=True)
    second = bootstrap_band(a, geometric=True)
    for k in ("centre", "low", "high"):
        assert getattr(first, k).tobytes() == getattr(second, k).tobytes()
    counts = resample_counts(5)
    assert np.array_equal(counts, resample_counts(5))
    assert np.all(counts.sum(axis=1) == 5) and counts.shape == (RESAMPLES, 5)
    # real resamples: most of the 126 multisets of 5 trials occur, each trial about once
    assert len({row.tobytes() for row in counts}) > 100
    assert np.allclose(counts.mean(axis=0), 1.0, atol=0.05)
    grid = np.geomspace(a.min(), a.max(), 30)
    lo, hi = ecdf_band(list(a), grid)
    lo2, hi2 = ecdf_band(list(a), grid)
    assert lo.tobytes() == lo2.tobytes() and hi.tobytes() == hi2.tobytes()
    assert np.all((0 <= lo) & (lo <= hi) & (hi <= 1)) and np.all(np.diff(lo) >= 0)


def _error_runs(a: np.ndarray) -> list[dict]:
    return [{"position_error_m": row.tolist()} for row in a]


def test_axis_limits_contain_the_central_lines():
    """One outlying trial in one group: every central line stays inside the axis; the
    outlier's band does not set the scale. Regret axes do not go below zero."""
    arrays = {"h-etp": _skewed(3), "oracle": _skewed(4)[:3] / 1e3}
    groups = {k: _error_runs(a) for k, a in arrays.items()}
    fig = plots.draw_curves(groups, "position_error_m", "t", "error (m)", logy=True)
    lo, hi = fig.axes[0].get_ylim()
    for a in arrays.values():
        centre = np.exp(np.log(a).mean(axis=0))
        assert lo <= centre.min() and centre.max() <= hi
    points = [
        {"label": p, "family": p, "trials": 4, "settle": 0, "fa": fa, "fa_lo": fa, "fa_hi": fa,
         "ratio": r, "ratio_lo": r / 2, "ratio_hi": r * h, "ratio_late": r,
         "ratio_late_lo": r, "ratio_late_hi": r}
        for p, fa, r, h in (("oracle", 0.0, 1.0, 1.0), ("c-etp", 37.0, 1.1, 1.2),
                            ("mc", 0.0, 1.8, 200.0))
    ]  # fmt: skip
    fig = plots.draw_tradeoff(points, "t")
    lo, hi = fig.axes[0].get_ylim()
    assert lo <= 1.0 and 1.8 <= hi < 200.0 * 1.8  # MC's interval is cut, not the scale
    assert "cut at the frame" in fig.axes[0].get_title()


def test_regret_figure_bounds_and_bytes(summaries, tmp_path):
    runs = json.loads((summaries / "main.json").read_text())["runs"]
    groups = {p: [r for r in runs if r["policy"] == p] for p in ("h-etp", "c-etp", "random")}
    fig = plots.draw_regret(groups, "t")
    cum, avg, rel = fig.axes[:3]
    assert cum.get_ylim()[0] >= 0 and rel.get_ylim()[0] >= 0 and rel.get_ylim()[1] <= 1
    for runs_ in groups.values():
        med = np.median([r["cumulative_regret"] for r in runs_], axis=0)
        assert cum.get_ylim()[0] <= med.min() and med.max() <= cum.get_ylim()[1]
    made = []
    for k in range(2):  # same input -> same bytes, for each kind of band
        d = tmp_path / str(k)
        d.mkdir()
        made.append([
            plots.regret_figure(groups, d / "r.png", "t").read_bytes(),
            plots.curve_figure(groups, "position_error_m", d / "e.png", "t", "m",
                               logy=True).read_bytes(),
            plots.ecdf_figure(groups, d / "c.png", "t", start=SETTLE).read_bytes(),
        ])  # fmt: skip
    assert made[0] == made[1]


def test_long_run_takes_its_own_scenario_and_refuses_a_path_out_of_range(tmp_path):
    from crn_hil.study.report_recipe import RecipeError, load_recipe

    recipe = tmp_path / "study.toml"
    recipe.write_text(RECIPE.replace("[long_run]\n", '[long_run]\nscenario = "loop"\n'))
    lr = load_recipe(recipe).long_run
    assert lr.scenario.name == "loop" and lr.frames == 30
    assert lr.scenario.target.loop and lr.policies == ("mc",)
    shipped = load_recipe("replays/paper-study.toml").long_run
    assert shipped.scenario.name == "loop" and shipped.frames == 3500
    recipe.write_text(
        RECIPE.replace('scenario = "quick"', 'scenario = "paper"').replace(
            "frames = 30\ntrials = 1", "frames = 3500\ntrials = 1"
        )
    )
    with pytest.raises(RecipeError, match=r"\[long_run\] frames = 3500 on scenario 'paper'.*loop"):
        load_recipe(recipe)
