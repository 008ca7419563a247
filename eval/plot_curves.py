"""Learning curves from run folders, like the paper's Figure 2: test win rate against environment
steps, one panel per scenario, one line per method, the mean over seeds with a 95% band.

    python eval/plot_curves.py --runs results/grid/runs --out figures/win_rate
    python eval/plot_curves.py --runs results/grid/runs --metric return --envs 3s_vs_4z 2s3z --out figures/return
    python eval/plot_curves.py --runs results/grid/runs --metric distance --envs navigation --out figures/navigation

The band is a Student-t interval over seeds at each evaluation step (eval/runs.py: mean_ci):
mean +- t_{0.975, n-1} s / sqrt(n). ``--smooth k`` first replaces each seed's value at an
evaluation by the mean of its last k evaluations (a trailing window, so nothing comes from the
future). Writes ``<out>.png``, ``<out>.svg`` and ``<out>.csv`` (env,
method, env_steps, mean, low, high, seeds).
"""

from __future__ import annotations

import math
import os
import sys
import textwrap
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402
from matplotlib.ticker import EngFormatter  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from eval.runs import aligned, counted, find_runs, group, label, mean_ci, save_figure, write_rows  # noqa: E402

METRIC_TITLES = {"win_rate": "test win rate", "return": "test return", "beta": "beta (communication overhead)",
                 "distance": "average distance to landmarks", "collisions": "collisions per episode",
                 "catches": "catches per episode"}


@dataclass
class CurveArgs:
    """Plot a metric of metrics.csv against env steps, mean over seeds with a 95% band."""

    runs: tuple[str, ...] = ("runs",)
    """folders holding run folders"""
    out: str = "figures/win_rate"
    """output path without extension (.png, .svg and .csv are written)"""
    metric: str = "win_rate"
    """a column of metrics.csv: win_rate, return, beta, td_loss, or an env's own (distance, collisions, ...)"""
    envs: tuple[str, ...] = ()
    """panels to draw (default: every env found)"""
    methods: tuple[str, ...] = ()
    """lines to draw (default: every method found)"""
    confidence: float = 0.95
    """confidence level of the band"""
    smooth: int = 1
    """average each seed over its last this many evaluations first (1: raw; one evaluation is only
    --eval-episodes battles, so single points are noisy)"""


def curves(args: CurveArgs) -> list[dict]:
    """The rows of the CSV: one per (env, method, evaluation step)."""
    if not 0 < args.confidence < 1:
        raise ValueError(f"--confidence must be between 0 and 1, got {args.confidence}")
    if args.smooth < 1:
        raise ValueError(f"--smooth must be >= 1, got {args.smooth}")
    runs = [r for r in find_runs(args.runs) if (not args.envs or r.env in args.envs)
            and (not args.methods or r.method in args.methods)]
    if not runs:
        raise ValueError(f"no run folders found in {', '.join(args.runs)}"
                         + (f" for envs {', '.join(args.envs)}" if args.envs else "")
                         + (f" and methods {', '.join(args.methods)}" if args.methods else ""))
    rows = []
    for env, by_method in group(runs, args.envs).items():
        for method, method_runs in by_method.items():
            if not any(args.metric in r.metrics for r in method_runs):
                raise ValueError(f"metrics.csv of {env} {method} has no column {args.metric!r}; it has "
                                 f"{', '.join(method_runs[0].metrics)}")
            steps, values = aligned(method_runs, args.metric)
            values = trailing_mean(values, args.smooth)
            mean, low, high = mean_ci(values, args.confidence)
            rows += [{"env": env, "method": method, "env_steps": int(s), "mean": m, "low": lo, "high": hi,
                      "seeds": len(values)} for s, m, lo, hi in zip(steps, mean, low, high, strict=True)]
    return rows


def trailing_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Each column replaced by the mean of itself and the ``window - 1`` columns before it."""
    if window == 1:
        return values
    sums = np.cumsum(np.pad(values, ((0, 0), (1, 0))), axis=1)
    ends = np.arange(1, values.shape[1] + 1)
    starts = np.maximum(ends - window, 0)
    return (sums[:, ends] - sums[:, starts]) / (ends - starts)


def plot(rows: list[dict], metric: str, out: str, confidence: float, smooth: int = 1) -> None:
    env_names = list(dict.fromkeys(r["env"] for r in rows))
    cols = min(3, len(env_names))
    nrows = math.ceil(len(env_names) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.3 * nrows), squeeze=False)
    colors = {}
    for ax, env in zip(axes.flat, env_names, strict=False):
        for method in dict.fromkeys(r["method"] for r in rows if r["env"] == env):
            part = [r for r in rows if r["env"] == env and r["method"] == method]
            steps = [r["env_steps"] for r in part]
            color = colors.setdefault(method, f"C{len(colors)}")
            ax.plot(steps, [r["mean"] for r in part], color=color,
                    label=f"{label(method)} ({counted(part[0]['seeds'], 'seed')})")
            low, high = np.array([r["low"] for r in part]), np.array([r["high"] for r in part])
            if metric in ("win_rate", "beta"):  # a rate's band is drawn inside [0, 1]; the CSV keeps it whole
                low, high = low.clip(0, 1), high.clip(0, 1)
            ax.fill_between(steps, low, high, color=color, alpha=0.2, linewidth=0)
        # A run named by many env options (unit_overrides, say) would run into its neighbours' titles:
        # wrapped between options, at 9 pt 45 characters a line.
        title = textwrap.fill(env.replace(",", ", "), 45)
        ax.set_title(title, fontsize=12 if len(env) <= 32 else 9)
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 200k, 1M: long step counts would overlap
        ax.set_ylabel(METRIC_TITLES.get(metric, metric))
        if metric in ("win_rate", "beta"):
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(env_names):]:
        ax.set_visible(False)
    window = f", each seed averaged over its last {smooth} evaluations" if smooth > 1 else ""
    title = f"{METRIC_TITLES.get(metric, metric)}: mean over seeds, {confidence:.0%} t-interval{window}"
    fig.suptitle(textwrap.fill(title, width=int(13 * fig.get_figwidth())), fontsize=10)  # ~13 characters an inch
    save_figure(fig, out)


def main() -> None:
    args = tyro.cli(CurveArgs)
    try:
        rows = curves(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    plot(rows, args.metric, args.out, args.confidence, args.smooth)
    write_rows(rows, args.out + ".csv")
    print(f"wrote {args.out}.png, {args.out}.svg and {args.out}.csv")


if __name__ == "__main__":
    main()
