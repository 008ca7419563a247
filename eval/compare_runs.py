"""Two sets of runs of one method, the same envs and seeds, side by side: whether they learn the
same per env step, and how soon each reaches a win rate in wall-clock time.

    python eval/compare_runs.py --before results/grid/runs results/training_speed/runs_before_b6a152f \
        --after results/training_speed/runs_after --method vbc_vdn --envs 3m 3s_vs_4z \
        --out results/training_speed/learning

For code that should compute the same thing faster (the learner's speed-up): the curves against
env steps should overlap within their bands, the curves against minutes should not. Writes
``<out>.png``/``.svg`` (per env: test win rate against env steps, mean over seeds with a 95%
Student-t band, and each seed's win rate against minutes of wall time) and ``<out>.md``/``.csv``
(per env and set: each seed's mean of its last 5 evaluations, their mean and interval, Welch's
t-test between the sets, the median first step and minute at which a seed reached ``--reach``,
and the runs' throughput in env steps per second).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")  # files only; no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402
from scipy import stats  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from eval.runs import Run, aligned, counted, final_values, find_runs, mean_ci, save_figure, write_table  # noqa: E402


@dataclass
class CompareArgs:
    before: tuple[str, ...]
    """folders of the first set's runs (e.g. the committed runs of older code); several may be given"""
    after: tuple[str, ...]
    """folders of the second set's runs"""
    method: str = "vbc_vdn"
    """the method both sets ran (its exp_name)"""
    envs: tuple[str, ...] = ("3m", "3s_vs_4z")
    """envs to compare, in this order"""
    reach: float = 0.8
    """the test win rate whose first step and minute are reported"""
    last: int = 5
    """evaluations averaged at the end of each run"""
    out: str = "results/training_speed/learning"
    """output path without extension"""


def first_reach(run: Run, level: float) -> tuple[float, float]:
    """(env steps, minutes of wall time) of the run's first evaluation at or above ``level``; nan if none."""
    reached = np.flatnonzero(run.metrics["win_rate"] >= level)
    if not len(reached):
        return math.nan, math.nan
    return float(run.metrics["env_steps"][reached[0]]), float(run.metrics["wall_time"][reached[0]]) / 60


def chosen_runs(args: CompareArgs) -> dict[str, dict[str, list[Run]]]:
    """{env: {"before": runs, "after": runs}} of ``args.method``, the folders read once; a
    ValueError names the folders that lack an env's runs."""
    sets = {"before": find_runs(args.before), "after": find_runs(args.after)}
    chosen = {}
    for env in args.envs:
        chosen[env] = {name: [r for r in runs if r.env == env and r.method == args.method]
                       for name, runs in sets.items()}
        if not all(chosen[env].values()):
            raise ValueError(f"no {args.method} runs on {env} in " + " and ".join(
                " + ".join(getattr(args, name)) for name, runs in chosen[env].items() if not runs))
    return chosen


def compare(args: CompareArgs, chosen: dict[str, dict[str, list[Run]]]) -> list[dict]:
    rows = []
    for env, sets in chosen.items():
        finals = {name: final_values(runs, "win_rate", args.last) for name, runs in sets.items()}
        welch = stats.ttest_ind(finals["before"], finals["after"], equal_var=False).pvalue
        for name, runs in sets.items():
            reach = np.array([first_reach(r, args.reach) for r in runs])
            median_steps, median_minutes = (np.nanmedian(reach, axis=0) if np.isfinite(reach).any()
                                            else (math.nan, math.nan))
            mean, low, high = mean_ci(finals[name][:, None])
            rows.append({"env": env, "set": name, "runs": " + ".join(getattr(args, name)), "seeds": len(runs),
                         "final_win_rates": " ".join(f"{v:.3f}" for v in finals[name]),
                         "final_mean": float(mean[0]), "final_low": float(low[0]), "final_high": float(high[0]),
                         "welch_p": float(welch), "reached": int(np.isfinite(reach[:, 0]).sum()),
                         "median_steps_to_reach": float(median_steps), "median_minutes_to_reach": float(median_minutes),
                         "steps_per_second": float(np.mean([r.metrics["steps_per_second"][-1] for r in runs]))})
    return rows


def plot(args: CompareArgs, chosen: dict[str, dict[str, list[Run]]]) -> None:
    colors = {"before": "tab:gray", "after": "tab:blue"}
    fig, axes = plt.subplots(2, len(chosen), figsize=(5 * len(chosen), 7), squeeze=False)
    for col, (env, sets) in enumerate(chosen.items()):
        for name, runs in sets.items():
            steps, values = aligned(runs, "win_rate")
            mean, low, high = mean_ci(values)
            top, bottom = axes[0, col], axes[1, col]
            top.plot(steps, mean, color=colors[name], label=f"{name} ({counted(len(runs), 'seed')})")
            top.fill_between(steps, low, high, color=colors[name], alpha=0.2)
            for k, run in enumerate(runs):
                bottom.plot(run.metrics["wall_time"] / 60, run.metrics["win_rate"], color=colors[name], lw=0.9,
                            label=name if k == 0 else None)
        axes[0, col].set(title=f"{env}: {args.method}", xlabel="env steps", ylabel="test win rate", ylim=(-0.02, 1.02))
        axes[1, col].set(xlabel="wall time (minutes)", ylabel="test win rate, each seed", ylim=(-0.02, 1.02))
        axes[1, col].axhline(args.reach, color="k", lw=0.6, ls=":")
        for ax in axes[:, col]:
            ax.legend(fontsize=8)
    save_figure(fig, args.out)


def main() -> None:
    args = tyro.cli(CompareArgs)
    try:
        chosen = chosen_runs(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    rows = compare(args, chosen)
    plot(args, chosen)
    lines = [f"| env | set | seeds | last-{args.last} win rate of each seed | mean [95% CI] | Welch p | "
             f"first {args.reach:.0%}: seeds, median step, median minute | env steps/s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['env']} | {r['set']} ({r['runs']}) | {r['seeds']} | {r['final_win_rates']} | "
                     f"{r['final_mean']:.3f} [{r['final_low']:.3f}, {r['final_high']:.3f}] | {r['welch_p']:.2f} | "
                     f"{r['reached']}, {r['median_steps_to_reach']:,.0f}, {r['median_minutes_to_reach']:.1f} | "
                     f"{r['steps_per_second']:,.0f} |")
    write_table("\n".join(lines) + "\n", rows, args.out)
    print("\n".join(lines))
    print(f"wrote {args.out}.png, .svg, .md, .csv")


if __name__ == "__main__":
    main()
