"""The report's figures, drawn from summary-JSON run entries (pure plotting, Agg backend).

Every figure is drawn by a ``draw_*`` function from plain data (run dicts as in the summary
JSON, or the dicts the report builds from them) and written by its ``*_figure`` twin. No
pyplot: each figure is its own ``Figure`` rendered by the Agg canvas, so nothing global is
touched and the same input gives the same bytes.

Each figure's title says what its lines and bands are (the texts below, also used by the
report's captions). Axis limits show every central line whole and a band only as far as
half the central lines' span beyond them, so one outlying trial does not flatten the rest;
a title says when a band or interval is cut at the frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import FixedLocator, FuncFormatter, MaxNLocator, NullLocator

from crn_hil.files import atomic_output
from crn_hil.study.stats import (
    CONFIDENCE,
    RESAMPLES,
    Band,
    bootstrap_band,
    ecdf,
    ecdf_band,
    quartile_band,
)

Runs = Sequence[Mapping[str, Any]]
Groups = Mapping[str, Runs]  # curve label -> run entries (one per trial)

COLOURS = {
    "oracle": "#000000",
    "c-etc": "#1f77b4",
    "c-etp": "#2ca02c",
    "h-etp": "#d62728",
    "etp": "#ff7f0e",
    "mc": "#9467bd",
    "random": "#7f7f7f",
}
_EXTRA = ["#8c564b", "#e377c2", "#bcbd22", "#17becf", "#aec7e8", "#ffbb78"]
DPI = 110
_CASE_COLOURS = ["#d62728", "#1f77b4", "#2ca02c"]  # worst, typical, best
_CASE_STYLES = ["-", "-", ":"]
_CASE_WIDTHS = [1.5, 3.5, 2.0]
_ECDF_POINTS = 400  # grid of the ECDF band (log-spaced over the errors shown)
ECDF_SHOWN = (0.1, 99.9)  # percentiles of all errors the ECDF's x axis spans
ERROR_SMOOTH = 10  # frames: error.png averages each trial's error over a trailing window
_REACH = 0.5  # how far past the central lines a band may stretch the axis (share of span)

BOOTSTRAP = f"percentile bootstrap, {RESAMPLES} resamples of whole trials, fixed seed"
MEAN_CI = f"line: mean over trials; band: its {CONFIDENCE:.0%} bootstrap interval"
GEO_CI = f"line: geometric mean over trials; band: its {CONFIDENCE:.0%} bootstrap interval"
MEDIAN_IQR = "line: median over trials; band: inter-quartile range of the trials"
ECDF_CI = (
    f"line: ECDF pooled over trials and frames; band: its {CONFIDENCE:.0%} bootstrap "
    "interval over trials"
)
CUT = "bands cut at the frame continue beyond it"


def colour(label: str, index: int = 0) -> str:
    return COLOURS.get(label.split(" ")[0], _EXTRA[index % len(_EXTRA)])


def _figure(rows: int = 1, cols: int = 1, size=(7.5, 4.6)) -> tuple[Figure, Any]:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, squeeze=False)


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    with atomic_output(path) as tmp:  # a reader never sees half a figure
        fig.savefig(tmp, dpi=DPI, format="png", metadata={"Software": None})
    return path


def _curves(runs: Runs, key: str, start: int = 0) -> np.ndarray:
    """(trials, frames) array of a per-frame key; runs cut to the shortest one."""
    n = min(len(r[key]) for r in runs)
    return np.array(
        [[np.nan if v is None else v for v in r[key][start:n]] for r in runs], dtype=float
    )


def _shown(values: np.ndarray, log: bool) -> np.ndarray:
    """``values`` as a log axis can show them: zero (the oracle's regret) becomes a gap,
    not a streak clipped to the bottom of the axis."""
    v = np.asarray(values, dtype=float)
    return np.where(v > 0, v, np.nan) if log else v


def view_limits(
    bands: Sequence[Band], log: bool = False, floor: float | None = None, ceiling=None
) -> tuple[float, float] | None:
    """Axis limits holding every central line whole and each band up to ``_REACH`` times
    the central lines' span beyond them (in the axis' own scale, decades on a log axis);
    ``floor`` / ``ceiling`` bound a quantity's domain (0 for regret). None if nothing is
    finite."""

    def flat(attr: str) -> np.ndarray:
        v = np.concatenate([_shown(getattr(b, attr), log).ravel() for b in bands])
        v = v[np.isfinite(v)]
        return np.log10(v) if log else v

    centre, low, high = flat("centre"), flat("low"), flat("high")
    if centre.size == 0:
        return None
    c0, c1 = float(centre.min()), float(centre.max())
    span = c1 - c0 or max(abs(c1) * 0.2, 0.1 if log else 1e-12)
    lo = max(min(c0, float(low.min(initial=c0))), c0 - _REACH * span)
    hi = min(max(c1, float(high.max(initial=c1))), c1 + _REACH * span)
    pad = 0.04 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    if log:
        lo, hi = 10.0**lo, 10.0**hi
    if floor is not None:
        lo = max(lo, floor)
    if ceiling is not None:
        hi = min(hi, ceiling)
    return lo, hi


def _limit(ax, bands: Sequence[Band], log: bool = False, floor=None, ceiling=None) -> bool:
    """Set the y limits from ``bands``; True if a band is cut by them."""
    lim = view_limits(bands, log, floor, ceiling)
    if lim is None:
        return False
    ax.set_ylim(*lim)
    lows = [_shown(b.low, log) for b in bands]
    highs = [_shown(b.high, log) for b in bands]
    with np.errstate(invalid="ignore"):
        return any(np.nanmin(v, initial=lim[0]) < lim[0] for v in lows) or any(
            np.nanmax(v, initial=lim[1]) > lim[1] for v in highs
        )


def _plain_log_ticks(ax) -> None:
    """Label a log y axis in plain numbers (0.9, 1, 2); on an axis spanning less than a
    factor of 3 (a ratio near 1) evenly spaced ticks, where a log axis would show one."""
    lo, hi = ax.get_ylim()
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    ax.yaxis.set_major_formatter(plain)
    if hi / lo < 3:
        ax.yaxis.set_major_locator(
            FixedLocator(MaxNLocator(nbins=8, steps=[1, 2, 5, 10]).tick_values(lo, hi))
        )
        ax.yaxis.set_minor_locator(NullLocator())
    elif hi / lo < 30:
        ax.yaxis.set_minor_formatter(plain)


def _draw(ax, x, band: Band, c: str, label: str | None = None, log: bool = False) -> None:
    n = band.centre.size
    ax.plot(x[:n], _shown(band.centre, log), color=c, lw=1.4, label=label)
    ax.fill_between(x[:n], _shown(band.low, log), _shown(band.high, log), color=c,
                    alpha=0.2, lw=0)  # fmt: skip


def relative_regret(run: Mapping[str, Any]) -> np.ndarray:
    """Per-frame regret as a fraction of the optimal utility: r / (U + r), U the true
    utility of the chosen matching (sum of the chosen linear SINRs, collisions included)."""
    u = np.array([sum(10 ** (v / 10) for v in row) for row in run["sinr_true_db"]])
    r = np.asarray(run["regret"], dtype=float)
    return r / np.maximum(u + r, 1e-300)


def _smooth(a: np.ndarray, width: int) -> np.ndarray:
    """Trailing moving average along the last axis (shorter windows at the start; NaN
    entries, frames without an estimate, are left out of their windows)."""
    if width <= 1:
        return a
    finite = np.isfinite(a)

    def trailing_sum(v: np.ndarray) -> np.ndarray:
        c = np.cumsum(v, axis=-1)
        out = c.copy()
        out[..., width:] = c[..., width:] - c[..., :-width]
        return out

    with np.errstate(invalid="ignore", divide="ignore"):
        return trailing_sum(np.where(finite, a, 0.0)) / trailing_sum(finite.astype(float))


def draw_regret(groups: Groups, title: str, smooth: int = 10) -> Figure:
    """Cumulative regret R(k) and R(k) / k (median, inter-quartile band: a few trials with a
    close approach carry the mean), and the per-frame regret relative to the optimal
    utility (trailing mean over ``smooth`` frames; mean, bootstrap interval), vs frame."""
    fig, axes = _figure(1, 3, size=(15, 4.6))
    frames = max(min(len(r["regret"]) for r in runs) for runs in groups.values())
    x = np.arange(1, frames + 1)
    drawn: list[list[Band]] = [[], [], []]
    for i, (label, runs) in enumerate(groups.items()):
        cum = _curves(runs, "cumulative_regret")
        n = cum.shape[1]
        rel = _smooth(np.array([relative_regret(r)[:n] for r in runs]), smooth)
        bands = (quartile_band(cum), quartile_band(cum / x[:n]), bootstrap_band(rel))
        for j, band in enumerate(bands):
            name = f"{label} ({len(runs)})" if j == 0 else None
            _draw(axes[0, j], x, band, colour(label, i), name, log=j == 1)
            drawn[j].append(band)
    for ax in axes[0, :2]:  # regret spans decades between policies and trials
        ax.set_yscale("log", nonpositive="mask")
    cut = [
        _limit(axes[0, 0], drawn[0], log=True),
        _limit(axes[0, 1], drawn[1], log=True),
        _limit(axes[0, 2], drawn[2], floor=0.0, ceiling=1.0),
    ]
    whats = (MEDIAN_IQR, MEDIAN_IQR, f"{MEAN_CI}\n({BOOTSTRAP})")
    for ax, what, c in zip(axes[0], whats, cut, strict=True):
        ax.set_title(what + (f"\n({CUT})" if c else ""), fontsize=8)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set(xlabel="frame k", ylabel="cumulative regret R(k) (linear SINR units)")
    axes[0, 1].set(xlabel="frame k", ylabel="average regret per frame, R(k) / k")
    axes[0, 2].set(xlabel="frame k", ylabel=f"regret / optimal utility ({smooth}-frame mean)")
    axes[0, 0].legend(fontsize=7, title="policy (trials)", title_fontsize=7)
    fig.suptitle(f"{title}\nlog axes: zero regret (the oracle's) is not drawn", fontsize=10)
    return fig


def regret_figure(groups: Groups, path: str | Path, title: str, smooth: int = 10) -> Path:
    """``draw_regret`` written to ``path``."""
    return _save(draw_regret(groups, title, smooth), path)


def draw_curves(
    groups: Groups,
    key: str,
    title: str,
    ylabel: str,
    logy: bool = False,
    skip: Sequence[str] = (),
    smooth: int = 1,
) -> Figure:
    """A per-frame key vs frame, one curve per label: on a linear axis the mean over
    trials, on a log axis (positive, skewed quantities such as the error) the geometric
    mean; each with its bootstrap interval. ``smooth`` > 1: each trial's values are first
    averaged over a trailing window of that many frames (frame-to-frame noise of one
    trial would otherwise hide the differences between curves)."""
    fig, axes = _figure()
    ax = axes[0, 0]
    bands = []
    for i, (label, runs) in enumerate(groups.items()):
        if label in skip:
            continue
        band = bootstrap_band(_smooth(_curves(runs, key), smooth), geometric=logy)
        x = np.arange(1, band.centre.size + 1)
        _draw(ax, x, band, colour(label, i), f"{label} ({len(runs)})", log=logy)
        bands.append(band)
    if logy:
        ax.set_yscale("log", nonpositive="mask")
    cut = _limit(ax, bands, log=logy, floor=None if logy else 0.0)
    ax.set(xlabel="frame k", ylabel=ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, title="policy (trials)", title_fontsize=7, ncols=2)
    what = (GEO_CI if logy else MEAN_CI) + (f"; {CUT}" if cut else "")
    each = (
        f"\neach trial first averaged over a trailing {smooth}-frame window" if smooth > 1 else ""
    )
    ax.set_title(f"{title}{each}\n{what}\n{BOOTSTRAP}", fontsize=8.5)
    return fig


def curve_figure(
    groups: Groups, key: str, path: str | Path, title: str, ylabel: str, **options: Any
) -> Path:
    """``draw_curves`` written to ``path`` (``options``: its logy, skip, smooth)."""
    return _save(draw_curves(groups, key, title, ylabel, **options), path)


def pooled(runs: Runs, key: str = "position_error_m", start: int = 0) -> np.ndarray:
    """Every frame >= ``start`` of every run, one flat array (None -> NaN)."""
    vals = [np.nan if v is None else v for r in runs for v in r[key][start:]]
    return np.asarray(vals, dtype=float)


def draw_ecdf(groups: Groups, title: str, start: int = 0) -> Figure:
    """Empirical CDF of the CC position error, pooled over trials and frames >= start, with
    a bootstrap band over trials (whole trials resampled)."""
    fig, axes = _figure()
    ax = axes[0, 0]
    per_trial = {lab: [pooled([r], start=start) for r in runs] for lab, runs in groups.items()}
    every = np.concatenate([v for vs in per_trial.values() for v in vs] or [np.zeros(0)])
    every = every[np.isfinite(every) & (every > 0)]
    # the first frames' transient reaches metres: the whole range would squeeze the body of
    # the curves into a third of the width, for a tail where F is already 0.999
    shown = np.percentile(every, ECDF_SHOWN) if every.size else None
    grid = np.geomspace(*shown, _ECDF_POINTS) if shown is not None else every
    for i, (label, vals) in enumerate(per_trial.items()):
        x, f = ecdf(np.concatenate(vals))
        if not x.size:
            continue
        c = colour(label, i)
        ax.step(x, f, where="post", color=c, lw=1.4, label=f"{label} ({len(vals)})")
        lo, hi = ecdf_band(vals, grid)
        ax.fill_between(grid, lo, hi, color=c, alpha=0.2, lw=0)
    ax.set(xlabel="CC position error (m)", ylabel="P(error <= x)", ylim=(0, 1.01))
    ax.set_xscale("log", nonpositive="mask")
    if shown is not None and shown[1] > shown[0]:
        ax.set_xlim(*shown)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right", title="policy (trials)", title_fontsize=7)
    frames = "every frame" if start == 0 else f"frames k >= {start}"
    span = f"x: the {ECDF_SHOWN[0]:g} % to {ECDF_SHOWN[1]:g} % quantiles of all errors"
    ax.set_title(f"{title}\n{frames}; {ECDF_CI}\n{BOOTSTRAP}; {span}", fontsize=8)
    return fig


def ecdf_figure(groups: Groups, path: str | Path, title: str, start: int = 0) -> Path:
    """``draw_ecdf`` written to ``path``."""
    return _save(draw_ecdf(groups, title, start), path)


def _interval(ps: Sequence[Mapping[str, Any]], key: str) -> list[list[float]]:
    """Matplotlib's asymmetric error-bar lengths (below, above) from ``key``_lo/_hi."""
    return [[p[key] - p[f"{key}_lo"] for p in ps], [p[f"{key}_hi"] - p[key] for p in ps]]


def draw_tradeoff(points: Sequence[Mapping[str, Any]], title: str) -> Figure:
    """Mean feedback F_a(K) against the position error, whole run and after convergence.

    ``points``: dicts with label, family (policy id), settle, and for each of fa, err,
    err_late, ratio, ratio_late the value and its interval (``<key>_lo``, ``<key>_hi``).
    err / err_late: mean over trials of each trial's mean error; ratio / ratio_late (if an
    oracle ran): geometric mean over trials of each trial's mean error over the oracle's on
    the same trial (paired: the geometry's spread cancels), which is then plotted. Points
    of the same family are joined (e.g. H-ETP's feedback periods)."""
    fig, axes = _figure(1, 2, size=(11, 4.8))
    paired = all(p.get("ratio") is not None for p in points) and bool(points)
    keys = (("ratio", "whole run"), ("ratio_late", "after convergence")) if paired else (
        ("err", "whole run"), ("err_late", "after convergence"))  # fmt: skip
    for j, (key, what) in enumerate(keys):
        ax = axes[0, j]
        families = dict.fromkeys(p["family"] for p in points)
        for i, fam in enumerate(families):
            ps = sorted((p for p in points if p["family"] == fam), key=lambda p: p["fa"])
            c = colour(fam, i)
            xs, ys = [p["fa"] for p in ps], [p[key] for p in ps]
            if len(ps) > 1:
                ax.plot(xs, ys, color=c, lw=1, alpha=0.7)
            ax.errorbar(xs, ys, xerr=_interval(ps, "fa"), yerr=_interval(ps, key), fmt="o",
                        color=c, ms=5, capsize=3, label=f"{fam} ({ps[0]['trials']})")  # fmt: skip
            texts: dict[tuple[float, float], list[str]] = {}  # variants on one spot share a label
            for p in ps if len(ps) > 1 else ():
                text = p["label"][len(fam) :].strip(" ()") or p.get("primary_text", "")
                texts.setdefault((p["fa"], p[key]), []).append(text)
            for xy, names in texts.items():
                ax.annotate(", ".join(names), xy, fontsize=6, xytext=(3, 5),
                            textcoords="offset points", rotation=30)  # fmt: skip
        ax.set_yscale("log")
        bands = [
            Band(*(np.array([p[k] for p in points]) for k in (key, f"{key}_lo", f"{key}_hi")),
                 np.array([p["trials"] for p in points]))
        ]  # fmt: skip
        cut = _limit(ax, bands, log=True)
        _plain_log_ticks(ax)
        settle = points[0]["settle"] if points else 0
        sub = "every frame" if key in ("err", "ratio") else f"frames k >= {settle}"
        ylabel = (
            f"error / oracle's error (same trial), {sub}"
            if paired
            else f"mean CC position error (m), {sub}"
        )
        ax.set(
            xlabel="mean feedback F_a(K) (values per node per frame)",
            ylabel=ylabel,
            xscale="symlog",
        )
        ax.set_xlim(left=-0.05)
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.grid(alpha=0.3, which="both")
        ax.set_title(what + (f" ({CUT.replace('bands', 'intervals')})" if cut else ""),
                     fontsize=9)  # fmt: skip
    axes[0, 0].legend(fontsize=7, title="policy (trials)", title_fontsize=7)
    centre = "geometric mean over trials of the per-trial ratio" if paired else "mean over trials"
    fig.suptitle(
        f"{title}\nx: mean over trials; y: {centre}; bars: {CONFIDENCE:.0%} bootstrap intervals "
        f"({BOOTSTRAP})",
        fontsize=9,
    )
    return fig


def tradeoff_figure(points: Sequence[Mapping[str, Any]], path: str | Path, title: str) -> Path:
    """``draw_tradeoff`` written to ``path``."""
    return _save(draw_tradeoff(points, title), path)


def roc_figure(roc: Mapping[str, Any], path: str | Path, title: str) -> Path:
    """Measured Pd against Pfa (per cell) for each case of ``roc["cases"]``."""
    fig, axes = _figure()
    ax = axes[0, 0]
    for i, case in enumerate(roc["cases"]):
        pfa = np.asarray(case["pfa"], dtype=float)
        pd = np.asarray(case["pd"], dtype=float)
        keep = pfa > 0
        c = _EXTRA[i % len(_EXTRA)] if case.get("reference") else _CASE_COLOURS[i % 3]
        style = "--" if case.get("reference") else _CASE_STYLES[i % 3]
        lw = 1.5 if case.get("reference") else _CASE_WIDTHS[i % 3]
        ax.plot(pfa[keep], pd[keep], style, color=c, lw=lw, label=case["label"])
        x0 = case["design_pfa_cell"]
        # no false alarm measured at the design threshold: drawn hollow at the floor
        hollow = x0 <= 0
        ax.plot([x0 if not hollow else roc["pfa_floor"]], [case["design_pd"]], "o", color=c,
                ms=6, mfc="none" if hollow else c)  # fmt: skip
    floor = roc.get("pfa_floor")
    if floor:
        ax.axvline(floor, color="#999999", lw=0.8, ls=":")
    ax.set(xlabel="P_fa (per range-Doppler cell)", ylabel="P_d", xscale="log", ylim=(-0.02, 1.02))
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(
        f"{title}: measured by the node DSP, {roc['blocks']} emulated blocks per case\n"
        "dots: the CFAR design threshold (hollow: no false alarm, P_fa below the dotted floor)",
        fontsize=9,
    )
    return _save(fig, path)


def scenario_figure(scene: Mapping[str, Any], path: str | Path, title: str) -> Path:
    """Nodes, the target's true path and the CC track of one trial."""
    fig, axes = _figure(size=(6.6, 6.2))
    ax = axes[0, 0]
    nodes = np.asarray(scene["nodes_m"], dtype=float) / 1e3
    truth = np.asarray(scene["target_m"], dtype=float) / 1e3
    track = np.asarray(scene["track_m"], dtype=float) / 1e3
    area = scene["area_m"] / 1e3
    ax.add_patch(Rectangle((0, 0), area, area, fill=False, ls=":", color="#999999"))
    ax.plot(truth[:, 0], truth[:, 1], color="#2ca02c", lw=3, alpha=0.5, label="target (truth)")
    ax.plot(track[:, 0], track[:, 1], color="#d62728", lw=1, label=f"CC track ({scene['policy']})")
    ax.plot(truth[0, 0], truth[0, 1], ">", color="#2ca02c", ms=8)
    ax.plot(nodes[:, 0], nodes[:, 1], "s", color="#1f77b4", ms=8, label="radar nodes")
    for m, (x, y) in enumerate(nodes):
        ax.annotate(f"R{m}", (x, y), xytext=(5, 5), textcoords="offset points", fontsize=8)
    ax.set(xlabel="x (km)", ylabel="y (km)", aspect="equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(f"{title}\nseed {scene['seed']}, {len(truth)} frames", fontsize=10)
    return _save(fig, path)
