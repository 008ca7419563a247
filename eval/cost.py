"""What the runs cost: training hours per map and method, from the run folders.

    python eval/cost.py --runs results/grid/runs --out figures/cost
    python eval/cost.py --runs results/grid/runs --cores 16 --runs-at-once 16

A run's training time is the last wall_time of its metrics.csv: vbc.py carries its clock over a
resume (a resumed session starts from its checkpoint's wall_time), so that value already sums
every session; the time a killed session spent after its last checkpoint, and the final test, are
not in it. A run's speed is its env steps over that time (the last row's steps_per_second covers
only the last session). Writes ``<out>.md`` and ``<out>.csv``: per map and method the runs, hours
per run and in all, CPU-hours (hours times threads per run) and env steps/s; a row per map over
its methods where there are several maps, and a total row; then the runs that went on without their
replay files (vbc.py --resume-without-replay), which departs from an uncut run.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from eval.runs import Run, find_runs, group, label, write_table  # noqa: E402


@dataclass
class CostArgs:
    """Training hours per map and method, and the machine they were measured on."""

    runs: tuple[str, ...]
    """folders holding run folders"""
    envs: tuple[str, ...] = ()
    """only these envs (as the runs name them; default: all)"""
    cores: int | None = None
    """cores of the machine the runs trained on (default: this machine's)"""
    threads_per_run: int = 1
    """threads each run had (eval/run_experiments.py's --threads-per-run)"""
    runs_at_once: int | None = None
    """runs side by side on that machine (default: cores // threads per run)"""
    out: str = "figures/cost"
    """output path without extension (.md and .csv are written)"""


def training_seconds(run: Run) -> float:
    """The run's training time: its last wall_time, which already sums the sessions of a resumed run."""
    wall = run.metrics.get("wall_time")
    if wall is None or not len(wall):
        raise ValueError(f"{run.path}: metrics.csv has no wall_time")
    return float(wall[-1])


def cost_row(env: str, method: str, runs: list[Run], threads: int) -> dict:
    seconds = np.array([training_seconds(r) for r in runs])
    steps = np.array([r.env_steps for r in runs], float)
    hours = seconds.sum() / 3600
    return {"env": env, "method": method, "runs": len(runs), "env_steps_per_run": float(steps.mean()),
            "hours_per_run": hours / len(runs), "hours": hours, "cpu_hours": hours * threads,
            "env_steps_per_second": float(steps.sum() / seconds.sum()) if seconds.sum() > 0 else float("nan")}


def selected_runs(args: CostArgs) -> list[Run]:
    """The runs the table covers, once the machine's figures are checked."""
    for name in ("cores", "threads_per_run", "runs_at_once"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    runs = [r for r in find_runs(args.runs) if not args.envs or r.env in args.envs]
    if not runs:
        raise ValueError(f"no run folders found in {', '.join(args.runs)}"
                         + (f" for envs {', '.join(args.envs)}" if args.envs else ""))
    return runs


def refilled(runs: list[Run]) -> list[str]:
    """The runs resumed without their replay files (vbc.py --resume-without-replay), each with the
    env steps where its buffer started empty again (test.json's replay_refills)."""
    return [f"{r.env} {label(r.method)} seed {r.seed} at step {', '.join(f'{s:,}' for s in r.test['replay_refills'])}"
            for r in runs if r.test and r.test.get("replay_refills")]


def cost(args: CostArgs, runs: list[Run] | None = None) -> list[dict]:
    """One row per (env, method), an "all" row per env (where there are several), then the total;
    of ``runs`` when given (``selected_runs``), else of the runs ``args`` selects."""
    runs = selected_runs(args) if runs is None else runs
    rows = []
    grouped = group(runs, args.envs)
    for env, by_method in grouped.items():
        rows += [cost_row(env, method, method_runs, args.threads_per_run) for method, method_runs in by_method.items()]
        if len(by_method) > 1 and len(grouped) > 1:  # with one env the total row says it
            rows.append(cost_row(env, "all", [r for rs in by_method.values() for r in rs], args.threads_per_run))
    rows.append(cost_row("all", "all", runs, args.threads_per_run))
    return rows


def machine(args: CostArgs) -> tuple[int, int]:
    """(cores, runs at once) of the machine the caption names."""
    cores = args.cores or os.cpu_count() or 1
    return cores, args.runs_at_once or max(1, cores // args.threads_per_run)


def markdown(rows: list[dict], args: CostArgs, refills: list[str] = ()) -> str:
    cores, at_once = machine(args)
    total = rows[-1]
    lines = [f"**Training time** on a {cores}-core CPU machine, {args.threads_per_run} thread(s) per run, {at_once} "
             f"run(s) at once: {total['hours']:,.1f} run-hours in all, about {total['hours'] / at_once:,.1f} hours "
             "of the machine's time at that many at once (each run's last metrics.csv wall_time, summed over resumed "
             "sessions; the final test not included)", "",
             "| map | method | runs | env steps per run | hours per run | hours | CPU-hours | env steps/s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        name = "**all**" if r["method"] == "all" else label(r["method"])
        env = "**all**" if r["env"] == "all" else r["env"]
        lines.append(f"| {env} | {name} | {r['runs']} | {r['env_steps_per_run']:,.0f} | {r['hours_per_run']:.2f} | "
                     f"{r['hours']:.2f} | {r['cpu_hours']:.2f} | {r['env_steps_per_second']:,.0f} |")
    lines += ["", "Runs resumed in a later session without their replay files, so with the buffer refilled from "
              f"empty there: {'; '.join(refills) if refills else 'none'}."]
    return "\n".join(lines) + "\n"


def main() -> None:
    args = tyro.cli(CostArgs)
    try:
        runs = selected_runs(args)
        rows = cost(args, runs)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    text = markdown(rows, args, refilled(runs))
    write_table(text, rows, args.out)
    print(text)
    print(f"wrote {args.out}.md and {args.out}.csv")


if __name__ == "__main__":
    main()
