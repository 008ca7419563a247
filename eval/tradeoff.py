"""The trade-off between winning and talking for one trained VBC model: test win rate against
beta over a grid of thresholds (delta1, delta2), with the Pareto front marked.

    python eval/tradeoff.py --checkpoint results/grid/runs/3s_vs_4z__vbc_vdn__1__*/model.pt --out figures/tradeoff

Every setting plays the same ``--episodes`` test battles (same seed), so the points compare.
The grid always includes the two ends: full communication (delta1 = inf, delta2 = -inf) and
none (delta1 = -inf: nobody asks). A point is on the Pareto front when no other point has a
beta at most as high and a win rate at least as high, one of the two strictly.

The recommended thresholds (how vbc.py's DEFAULTS are tuned) are the finite setting with the
lowest beta among those whose win rate is within ``--tolerance`` of the best finite setting's
(default: one binomial standard error of that best win rate over ``--episodes`` battles, the
noise of the measurement itself). Where no setting wins a battle (a model early in training),
the mean return decides instead, within one standard error of the best. Writes ``<out>.png``,
``<out>.svg`` and ``<out>.csv`` (delta1, delta2, win_rate, return, return_se, beta, pareto, own,
recommended).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import vbc  # noqa: E402
from eval.evaluate import EvalArgs, evaluate_settings  # noqa: E402
from eval.runs import label, save_figure, write_rows  # noqa: E402


@dataclass
class TradeoffArgs:
    """Win rate against beta over a grid of VBC thresholds for one model, Pareto front marked."""

    checkpoint: str
    """model.pt or checkpoint.pt of a VBC run"""
    out: str = "figures/tradeoff"
    """output path without extension (.png, .svg and .csv are written)"""
    delta1: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3, 1.0)
    """request thresholds of the grid"""
    delta2: tuple[float, ...] = (1e-5, 1e-4, 1e-3, 1e-2)
    """reply thresholds of the grid"""
    episodes: int = 64
    """test battles per setting"""
    seed: int = 12345
    """seed of the test battles"""
    tolerance: float | None = None
    """win-rate shortfall from the best setting still accepted for less talk (default: one standard error)"""
    env_kwargs: str = "{}"
    """env options as JSON that replace the run's own, e.g. '{"terrain": false}' to sweep on an open map"""


def pareto_front(win_rate: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """bool per point: no other point talks at most as much and wins at least as often, with one strictly."""
    win_rate, beta = np.asarray(win_rate, float), np.asarray(beta, float)
    no_worse = (beta[None, :] <= beta[:, None]) & (win_rate[None, :] >= win_rate[:, None])
    better = (beta[None, :] < beta[:, None]) | (win_rate[None, :] > win_rate[:, None])
    return ~(no_worse & better).any(axis=1)


def finite_settings(rows: list[dict]) -> list[int]:
    """Indices of the threshold settings proper (both thresholds finite), not the two ends."""
    return [i for i, r in enumerate(rows) if math.isfinite(r["delta1"]) and math.isfinite(r["delta2"])]


def recommend(rows: list[dict], episodes: int, tolerance: float | None = None) -> int:
    """Index of the cheapest finite-threshold setting that wins within ``tolerance`` of the best one.
    Where no setting wins a battle, the win rate says nothing: settings are then compared by mean
    return, within one standard error (``return_se``) of the best setting's."""
    finite = finite_settings(rows)
    if not finite:
        raise ValueError("no setting with finite thresholds to recommend")
    best = max(rows[i]["win_rate"] for i in finite)
    if best > 0:
        if tolerance is None:
            tolerance = math.sqrt(best * (1.0 - best) / episodes)
        good = [i for i in finite if rows[i]["win_rate"] >= best - tolerance - 1e-12]
        return min(good, key=lambda i: (rows[i]["beta"], -rows[i]["win_rate"]))
    top = max(finite, key=lambda i: rows[i]["return"])
    good = [i for i in finite if rows[i]["return"] >= rows[top]["return"] - rows[top]["return_se"] - 1e-12]
    return min(good, key=lambda i: (rows[i]["beta"], -rows[i]["return"]))


def sweep(args: TradeoffArgs) -> tuple[list[dict], vbc.Args]:
    """One row per setting (with its Pareto and own-threshold marks), and the run's settings."""
    _, run_args = vbc.load_learner(args.checkpoint)
    if not vbc.COMMS[run_args.comm].thresholds:
        raise ValueError(f"{args.checkpoint!r} is a --comm {run_args.comm} run; the trade-off needs a VBC model")
    if not args.delta1 or not args.delta2:
        raise ValueError("give at least one --delta1 and one --delta2")
    if args.tolerance is not None and not args.tolerance >= 0:
        raise ValueError(f"--tolerance must be >= 0, got {args.tolerance}")
    rows = []
    grids = [(args.delta1, args.delta2), ((math.inf,), (-math.inf,)), ((-math.inf,), (math.inf,))]
    if run_args.delta1 is not None and not (run_args.delta1 in args.delta1 and run_args.delta2 in args.delta2):
        grids.append(((run_args.delta1,), (run_args.delta2,)))  # the run's own thresholds, if not in the grid
    for d1s, d2s in grids:
        rows += evaluate_settings(EvalArgs(checkpoint=args.checkpoint, delta1=tuple(d1s), delta2=tuple(d2s),
                                           episodes=args.episodes, seed=args.seed, env_kwargs=args.env_kwargs))
    front = pareto_front(np.array([r["win_rate"] for r in rows]), np.array([r["beta"] for r in rows]))
    own = (run_args.delta1, run_args.delta2)
    rows = [{"delta1": r["delta1"], "delta2": r["delta2"], "win_rate": r["win_rate"], "return": r["return"],
             "return_se": r["return_se"], "beta": r["beta"], "pareto": bool(p),
             "own": (r["delta1"], r["delta2"]) == own}
            for r, p in zip(rows, front, strict=True)]
    chosen = recommend(rows, args.episodes, args.tolerance)
    for i, r in enumerate(rows):
        r["recommended"] = i == chosen
    return rows, run_args


def plot(rows: list[dict], title: str, out: str) -> None:
    fig, ax = plt.subplots(figsize=(5.5, 4))
    beta = np.array([r["beta"] for r in rows])
    win = np.array([r["win_rate"] for r in rows])
    ax.scatter(beta, win, s=18, color="0.6", label="threshold settings")
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["beta"])
    ax.step([r["beta"] for r in front], [r["win_rate"] for r in front], where="post", color="C3",
            label="Pareto front")
    ax.scatter([r["beta"] for r in front], [r["win_rate"] for r in front], s=28, color="C3", zorder=3)
    chosen = [r for r in rows if r.get("recommended")]
    ax.scatter([r["beta"] for r in chosen], [r["win_rate"] for r in chosen], s=90, facecolors="none",
               edgecolors="k", zorder=4, label="recommended")
    for r in rows:
        if r["own"] or math.isinf(r["delta1"]):
            name = "own thresholds" if r["own"] else ("full" if r["delta1"] > 0 else "none")
            ax.annotate(name, (r["beta"], r["win_rate"]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("beta (communication overhead)")
    ax.set_ylabel("test win rate")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=9)
    save_figure(fig, out)


def main() -> None:
    args = tyro.cli(TradeoffArgs)
    try:
        rows, run_args = sweep(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    plot(rows, f"{label(run_args.exp_name)} on {run_args.env}, seed {run_args.seed}: {args.episodes} battles each",
         args.out)
    write_rows(rows, args.out + ".csv")
    for r in rows:
        print(f"delta1 {r['delta1']:<8g} delta2 {r['delta2']:<8g} win {r['win_rate']:6.1%}  beta {r['beta']:.4f}"
              + ("  pareto" if r["pareto"] else "") + ("  own" if r["own"] else ""))
    chosen = next(r for r in rows if r["recommended"])
    print(f"recommended: --delta1 {chosen['delta1']:g} --delta2 {chosen['delta2']:g} "
          f"(win {chosen['win_rate']:.1%} at beta {chosen['beta']:.4f})")
    if not any(rows[i]["win_rate"] > 0 for i in finite_settings(rows)):
        print("note: no threshold setting won a battle, so the settings were compared by mean return "
              f"(this one {chosen['return']:.2f} +- {chosen['return_se']:.2f}); a model that wins says more")
    print(f"wrote {args.out}.png, {args.out}.svg and {args.out}.csv")


if __name__ == "__main__":
    main()
