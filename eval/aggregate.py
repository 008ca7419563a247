"""Performance over maps with rliable (Agarwal et al., NeurIPS 2021): interquartile mean, mean and
median of the final-test win rate with stratified-bootstrap intervals, an IQM learning curve, and the
probability of improvement for the paper's claims.

    python eval/aggregate.py --runs results/grid/runs --out figures/aggregate
    python eval/aggregate.py --runs results/grid/runs --envs 3m 2s3z --reps 50000

Each method's scores form an (n_seeds x n_maps) matrix: each run's final test (test.json) at its map's
common budget, or, for runs without one, the mean of its last ``--last`` evaluations. Only maps where
every ``--methods`` has runs count, and every method gives each map its first n seeds, n the smallest
count of any (map, method); while some map has 3 seeds (``MIN_SEEDS``) of every method, maps with fewer
wait rather than cut the others' seeds. The output says which maps and how many seeds entered. Intervals are 95%
percentile intervals of ``--reps`` stratified-bootstrap resamples (runs redrawn within each map,
``rly.get_interval_estimates``), seeded by ``--seed`` so that the same runs give the same numbers.

- IQM, mean and median over maps and seeds (``<out>_scores.png``/``.svg``);
- the IQM learning curve: each run's evaluation win rate (metrics.csv) at fractions of its map's
  budget, maps having budgets of their own (``<out>_curve.png``/``.svg``/``.csv``);
- P(X > Y), the probability that a run of X on a map beats one of Y, averaged over maps, for the
  paper's claim pairs, with a verdict: better where its interval lies above 0.5, worse below, else
  no clear difference; untested with fewer than 3 seeds per map and method (``MIN_SEEDS``) or fewer
  than 2 maps (``MIN_MAPS``).

Writes ``<out>.md`` (both tables, the maps and seeds), ``<out>_scores.csv``, ``<out>_improvement.csv``
and the figures.
"""

from __future__ import annotations

import os
import sys
import textwrap
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from eval.claims import UNTESTED  # noqa: E402
from eval.runs import (  # noqa: E402
    METHODS,
    Run,
    counted,
    end_of_training,
    final_value,
    find_runs,
    is_battle,
    label,
    save_figure,
    with_thresholds,
    write_rows,
)

# The paper's claims as (X, Y) pairs: X wins more than Y.
CLAIM_PAIRS = (("vbc_vdn", "vdn"), ("vbc_qmix", "qmix"), ("fc", "vdn"), ("fc", "qmix"), ("vbc_vdn", "schednet"),
               ("vbc_qmix", "schednet"), ("vbc_vdn", "fc"), ("vbc_qmix", "fc"))
COLORS = {m: f"C{i}" for i, m in enumerate(METHODS)}


@dataclass
class AggregateArgs:
    """IQM, mean and median over maps, an IQM learning curve and probabilities of improvement (rliable)."""

    runs: tuple[str, ...]
    """folders holding run folders"""
    envs: tuple[str, ...] = ()
    """maps to aggregate over (as the runs name them; default: every combat map found)"""
    methods: tuple[str, ...] = tuple(METHODS)
    """methods compared; a map counts only where each has runs"""
    reps: int = 2000
    """bootstrap resamples (rliable's default is 50,000: 25 times as long, some 3 minutes on this 2-core machine)"""
    seed: int = 0
    """seed of the bootstrap resamples"""
    points: int = 21
    """points of the learning curve, from 0 to the whole budget"""
    last: int = 5
    """evaluations averaged at the end of a run without a final test"""
    thresholds: Literal["own", "calibrated"] = "own"
    """VBC's final test at its own thresholds (args.json) or at those eval/calibrate.py's paper rule chose
    (calibrated: from each run's calibration.json)"""
    out: str = "figures/aggregate"
    """output path without extension"""


# rliable's own metrics.aggregate_iqm (scipy's trim_mean) and metrics.probability_of_improvement (one
# Mann-Whitney U test per map) give the same numbers but cost 0.3-1 ms a call, which the bootstrap
# makes --reps times: these are their vectorized equals (tests/test_report_tools.py checks them).
def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all scores: the mean of the middle half (a quarter cut at each end)."""
    flat = np.sort(np.asarray(scores, float), axis=None)
    cut = int(0.25 * flat.size)
    return float(flat[cut:flat.size - cut].mean())


def iqm_curve(scores: np.ndarray) -> np.ndarray:
    """``iqm`` at each point of the last axis of scores [seeds, maps, points]."""
    flat = np.sort(scores.reshape(-1, scores.shape[-1]), axis=0)
    cut = int(0.25 * flat.shape[0])
    return flat[cut:flat.shape[0] - cut].mean(axis=0)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 for a run of each on the same map, averaged over maps: x [seeds_x, maps],
    y [seeds_y, maps]."""
    x, y = np.asarray(x, float)[:, None, :], np.asarray(y, float)[None, :, :]
    return float(np.mean((x > y).mean(axis=(0, 1)) + 0.5 * (x == y).mean(axis=(0, 1))))


def scores_summary(scores: np.ndarray) -> np.ndarray:
    from rliable import metrics

    return np.array([iqm(scores), metrics.aggregate_mean(scores), metrics.aggregate_median(scores)])


def interval_estimates(scores: np.ndarray | tuple[np.ndarray, np.ndarray], func: Callable[..., np.ndarray],
                       reps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """rliable's point estimate and 95% stratified-bootstrap interval [2, ...] of ``func(scores)``
    (``scores`` a pair: the two resampled apart). rliable draws its resamples from NumPy's global
    generator whatever random_state says, so that is seeded here too (and restored after)."""
    from rliable import library as rly

    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=FutureWarning, module="arch")  # arch 7 deprecates random_state
            point, interval = rly.get_interval_estimates({"x": scores}, func, reps=reps,
                                                         random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(state)
    return point["x"], interval["x"]


# A stratified bootstrap of n runs a side draws among few distinct samples (one for n = 1, three for
# n = 2), so its interval says little: verdicts wait for this many seeds per map and method.
MIN_SEEDS = 3
# On one map, P(X > Y) is a per-map question (claims.py's Welch test answers it): three runs of X that
# all beat three of Y give [1, 1] in every resample, a rank test's p 0.10. Verdicts wait for two maps.
MIN_MAPS = 2


def untested(seeds: int, maps: int) -> str:
    """The verdict while the grid is too small for one, naming what it lacks."""
    if seeds < MIN_SEEDS:
        return UNTESTED if seeds == 1 else f"untested: {seeds} seeds"
    return f"untested: {maps} map"


def verdict(low: float, high: float) -> str:
    """The verdict on P(X > Y) from its interval."""
    if low > 0.5:
        return "better"
    if high < 0.5:
        return "worse"
    return "no clear difference"


def sentence(row: dict) -> str:
    if row["verdict"] not in ("better", "worse"):  # no clear difference, or untested
        return row["verdict"]
    return f"{label(row['x'])} {row['verdict']} than {label(row['y'])}"


def improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.array([probability_of_improvement(x, y)])


@dataclass
class Selection:
    """The runs that enter: per map and method its first ``seeds`` runs, and what was left out."""

    maps: list[str]
    runs: dict[tuple[str, str], list[Run]]
    seeds: int
    budgets: dict[str, int]
    notes: list[str]
    methods: tuple[str, ...]  # those of --methods that have runs


def select(args: AggregateArgs) -> Selection:
    """The maps where every method has runs (those with MIN_SEEDS of each, where some map has), and the
    first n seeds of each (map, method)."""
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown or not args.methods:
        raise ValueError(f"--methods takes {', '.join(METHODS)}; got {', '.join(unknown) or 'none'}")
    for name, low in (("reps", 100), ("points", 2), ("last", 1)):
        if getattr(args, name) < low:
            raise ValueError(f"--{name} must be >= {low}, got {getattr(args, name)}")
    found = [r for r in with_thresholds(find_runs(args.runs), args.thresholds) if r.method in args.methods]
    maps = list(args.envs) or sorted({r.env for r in found if is_battle(r.env)})
    notes, kept = [], []
    # A grid part-way: a method with no run on these maps yet is left out rather than every map with it.
    absent = [m for m in args.methods if not any(r.method == m and r.env in maps for r in found)]
    if absent and len(absent) < len(args.methods):
        notes.append(f"no runs yet of {', '.join(label(m) for m in absent)}: left out")
        args = replace(args, methods=tuple(m for m in args.methods if m not in absent))
    for env in maps:
        missing = [m for m in args.methods if not any(r.env == env and r.method == m for r in found)]
        if missing:
            notes.append(f"{env} left out: no runs of {', '.join(label(m) for m in missing)}")
        else:
            kept.append(env)
    if not kept:
        raise ValueError(f"no map under {', '.join(args.runs)} has runs of every method of --methods "
                         f"({', '.join(args.methods)})" + (": " + "; ".join(notes) if notes else ""))
    by = {(env, m): [r for r in found if r.env == env and r.method == m] for env in kept for m in args.methods}
    # Every map enters with as many seeds as the thinnest (map, method): a map just begun would cut the
    # others to its one seed, so while some map has MIN_SEEDS of every method, those below wait.
    thinnest = {env: min(len(by[env, m]) for m in args.methods) for env in kept}
    if max(thinnest.values()) >= MIN_SEEDS:
        for env in [env for env in kept if thinnest[env] < MIN_SEEDS]:
            notes.append(f"{env} left out: some method has {counted(thinnest[env], 'seed')} there, "
                         f"while other maps have {MIN_SEEDS} of every method")
            kept.remove(env)
        by = {(env, m): rs for (env, m), rs in by.items() if env in kept}
    seeds = min(len(rs) for rs in by.values())
    for (env, m), rs in by.items():
        if len(rs) > seeds:
            notes.append(f"{label(m)} on {env}: {len(rs)} seeds, the first {seeds} used "
                         f"(seeds {', '.join(str(r.seed) for r in rs[:seeds])})")
    by = {k: rs[:seeds] for k, rs in by.items()}  # find_runs sorts each method's runs by seed
    budgets = {env: min(r.env_steps for m in args.methods for r in by[env, m]) for env in kept}
    return Selection(kept, by, seeds, budgets, notes, args.methods)


def final_scores(sel: Selection, method: str, last: int) -> np.ndarray:
    """[seeds, maps]: each run's final win rate at its map's common budget."""
    return np.array([[final_value(sel.runs[env, method][i], "win_rate", last, sel.budgets[env]) for env in sel.maps]
                     for i in range(sel.seeds)])


def curve_scores(sel: Selection, method: str, fractions: np.ndarray) -> np.ndarray:
    """[seeds, maps, points]: each run's evaluation win rate at the fractions of its map's budget."""
    return np.array([[np.interp(fractions * sel.budgets[env], sel.runs[env, method][i].metrics["env_steps"],
                                sel.runs[env, method][i].metrics["win_rate"]) for env in sel.maps]
                     for i in range(sel.seeds)])


def aggregate(args: AggregateArgs) -> dict:
    """The selection, the score rows (IQM, mean, median), the curve rows and the improvement rows."""
    sel = select(args)
    args = replace(args, methods=sel.methods)
    scores = {m: final_scores(sel, m, args.last) for m in args.methods}
    score_rows = []
    for m in args.methods:
        point, interval = interval_estimates(scores[m], scores_summary, args.reps, args.seed)
        row = {"method": m, "maps": len(sel.maps), "seeds": sel.seeds}
        for i, name in enumerate(("iqm", "mean", "median")):
            row[name], row[f"{name}_low"], row[f"{name}_high"] = (float(point[i]), float(interval[0, i]),
                                                                   float(interval[1, i]))
        score_rows.append(row)
    fractions = np.linspace(0.0, 1.0, args.points)
    curve_rows = []
    for m in args.methods:
        point, interval = interval_estimates(curve_scores(sel, m, fractions), iqm_curve, args.reps, args.seed)
        curve_rows += [{"method": m, "fraction": float(f), "iqm": float(point[i]), "low": float(interval[0, i]),
                        "high": float(interval[1, i]), "maps": len(sel.maps), "seeds": sel.seeds}
                       for i, f in enumerate(fractions)]
    improvement_rows = []
    for x, y in CLAIM_PAIRS:
        if x in scores and y in scores:
            point, interval = interval_estimates((scores[x], scores[y]), improvement, args.reps, args.seed)
            low, high = float(interval[0, 0]), float(interval[1, 0])
            testable = sel.seeds >= MIN_SEEDS and len(sel.maps) >= MIN_MAPS
            improvement_rows.append({"x": x, "y": y, "probability": float(point[0]), "low": low, "high": high,
                                     "verdict": verdict(low, high) if testable else untested(sel.seeds, len(sel.maps)),
                                     "maps": len(sel.maps), "seeds": sel.seeds})
    return {"selection": sel, "scores": score_rows, "curve": curve_rows, "improvement": improvement_rows}


def interval(row: dict, name: str) -> str:
    return f"{row[name]:.1%} [{row[f'{name}_low']:.1%}, {row[f'{name}_high']:.1%}]"


def markdown(result: dict, args: AggregateArgs) -> str:
    sel = result["selection"]
    maps = ", ".join(f"{env} ({sel.budgets[env]:,} steps)" for env in sel.maps)
    sources = "; ".join(dict.fromkeys(end_of_training([r for m in sel.methods for r in sel.runs[env, m]], args.last,
                                                      "win_rate", sel.budgets[env]) for env in sel.maps))
    lines = [f"**Over {counted(len(sel.maps), 'map')}** ({maps}), {sel.seeds} seeds per map and method; "
             f"each run: {sources}. "
             f"Point estimates with 95% stratified-bootstrap intervals ({args.reps:,} resamples, seed {args.seed}).",
             ""]
    lines += [f"- {note}" for note in sel.notes] + ([""] if sel.notes else [])
    lines += ["| method | IQM | mean | median |", "|---|---|---|---|"]
    for r in result["scores"]:
        cells = [interval(r, name) for name in ("iqm", "mean", "median")]
        lines.append(f"| {label(r['method'])} | " + " | ".join(cells) + " |")
    lines += ["", "**Probability of improvement** P(X > Y): that a run of X beats a run of Y on the same map "
              "(ties count half), averaged over the maps; better where its interval lies above 0.5, worse where "
              f"below (with at least {MIN_SEEDS} seeds, as fewer give the bootstrap too few distinct resamples, "
              f"and {MIN_MAPS} maps, as on one the per-map Welch tests of the claims answer)", "",
              "| X | Y | P(X > Y) | 95% interval | verdict |", "|---|---|---|---|---|"]
    for r in result["improvement"]:
        lines.append(f"| {label(r['x'])} | {label(r['y'])} | {r['probability']:.2f} | "
                     f"[{r['low']:.2f}, {r['high']:.2f}] | {sentence(r)} |")
    return "\n".join(lines) + "\n"


def plot_scores(result: dict, out: str) -> None:
    from rliable import plot_utils

    rows = result["scores"]
    names = [label(r["method"]) for r in rows]
    points = {label(r["method"]): np.array([r["iqm"], r["mean"], r["median"]]) for r in rows}
    intervals = {label(r["method"]): np.array([[r["iqm_low"], r["mean_low"], r["median_low"]],
                                               [r["iqm_high"], r["mean_high"], r["median_high"]]]) for r in rows}
    fig, axes = plot_utils.plot_interval_estimates(points, intervals, ["IQM", "Mean", "Median"], algorithms=names,
                                                   colors={label(r["method"]): COLORS[r["method"]] for r in rows},
                                                   xlabel="", max_ticks=3, row_height=0.5)
    axes[1].set_xlabel("final-test win rate", fontsize="x-large")
    sel = result["selection"]
    fig.suptitle(textwrap.fill(f"{len(sel.maps)} maps ({', '.join(sel.maps)}), {sel.seeds} seeds each; 95% "
                               "stratified-bootstrap intervals", 110), fontsize=10)
    save_figure(fig, out)


def plot_curve(result: dict, out: str) -> None:
    sel = result["selection"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for method in dict.fromkeys(r["method"] for r in result["curve"]):
        part = [r for r in result["curve"] if r["method"] == method]
        fractions = [r["fraction"] for r in part]
        ax.plot(fractions, [r["iqm"] for r in part], color=COLORS[method], label=label(method))
        ax.fill_between(fractions, [r["low"] for r in part], [r["high"] for r in part], color=COLORS[method],
                        alpha=0.2, linewidth=0)
    ax.set_xlabel("fraction of the map's training budget")
    ax.set_ylabel("IQM of the evaluation win rate")
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    maps = ", ".join(f"{env} ({sel.budgets[env]:,} steps)" for env in sel.maps)
    ax.set_title(textwrap.fill(f"IQM over {len(sel.maps)} maps: {maps}; {sel.seeds} seeds each, 95% bootstrap bands",
                               90), fontsize=8)
    save_figure(fig, out)


def main() -> None:
    args = tyro.cli(AggregateArgs)
    try:
        result = aggregate(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    text = markdown(result, args)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out + ".md", "w") as f:
        f.write(text)
    for name in ("scores", "curve", "improvement"):
        write_rows(result[name], f"{args.out}_{name}.csv")
    plot_scores(result, args.out + "_scores")
    plot_curve(result, args.out + "_curve")
    print(text)
    print(f"wrote {args.out}.md, {args.out}_scores/_curve/_improvement.csv and {args.out}_scores/_curve.png/.svg")


if __name__ == "__main__":
    main()
