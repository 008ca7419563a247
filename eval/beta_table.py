"""The end-of-training table, like the paper's Table 2: methods by scenarios, beta (communication
overhead) with the paper's StarCraft II value beside ours where it has one, and the test win rate.

    python eval/beta_table.py --runs results/grid/runs --envs 3m 3s_vs_4z 2s3z --out figures/beta_table

Each run contributes its final test (test.json: 256 held-out battles), or, for runs without one,
the mean of its last ``--last`` evaluations (one evaluation is only ``--eval-episodes`` battles);
the cell is the mean over seeds +- the half-width of the 95% Student-t interval (eval/runs.py:
mean_ci). Writes ``<out>.md`` and ``<out>.csv``; with ``--headline PATH`` also the README's short
form: win rate and beta per map, VBC at the calibrated thresholds with its fixed pair's in brackets.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass
from typing import Literal

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import vbc  # noqa: E402
from eval.runs import counted, find_runs, label, scenario_of, summarize, with_thresholds, write_table  # noqa: E402

# The methods whose final test depends on thresholds (VBC's delta1 and delta2): the headline shows both.
WITH_THRESHOLDS = tuple(m.name for m in vbc.METHODS if vbc.COMMS[m.comm].thresholds)

# The paper's Table 2 (beta at the end of training in StarCraft II), as fractions.
PAPER_BETA: dict[str, dict[str, float]] = {
    "MMM": {"vbc_vdn": 0.0525, "vbc_qmix": 0.0536, "schednet": 0.50},
    "2s3z": {"vbc_vdn": 0.0433, "vbc_qmix": 0.0468, "schednet": 0.60},
    "3s5z": {"vbc_vdn": 0.2770, "vbc_qmix": 0.2813, "schednet": 0.625},
    "3s_vs_4z": {"vbc_vdn": 0.0507, "vbc_qmix": 0.0519, "schednet": 0.333},
    "6h_vs_8z": {"vbc_vdn": 0.3593, "vbc_qmix": 0.3616, "schednet": 0.667},
    "6z_vs_24zerg": {"vbc_vdn": 0.1213, "vbc_qmix": 0.1335, "schednet": 0.50},
    "navigation": {"vbc_vdn": 0.0880},
    "predator_prey": {"vbc_vdn": 0.1007},
}


@dataclass
class TableArgs:
    """Tabulate beta and win rate at the end of training, methods by scenarios."""

    runs: tuple[str, ...] = ("runs",)
    """folders holding run folders"""
    out: str = "figures/beta_table"
    """output path without extension (.md and .csv are written)"""
    last: int = 5
    """evaluations at the end of each run that are averaged where it has no final test"""
    envs: tuple[str, ...] = ()
    """columns (default: every env found)"""
    thresholds: Literal["own", "calibrated"] = "own"
    """VBC's final test at its own thresholds (args.json) or at those eval/calibrate.py's paper rule chose
    (calibrated: from each run's calibration.json)"""
    headline: str | None = None
    """also write the README's headline table here (Markdown): the maps with at least --headline-seeds
    seeds of every method, VBC calibrated with its own thresholds' figures in brackets"""
    headline_seeds: int = 3
    """the seeds a map needs of every method to appear in the headline table"""


def table(args: TableArgs) -> list[dict]:
    """One row per (env, method): the end-of-training mean, interval and seeds of win rate and beta."""
    runs = [r for r in with_thresholds(find_runs(args.runs), args.thresholds) if not args.envs or r.env in args.envs]
    if not runs:
        raise ValueError(f"no run folders found in {', '.join(args.runs)}")
    rows = summarize(runs, ("win_rate", "beta"), args.last, args.envs)
    for row in rows:
        row["paper_beta"] = PAPER_BETA.get(scenario_of(row["env"]), {}).get(row["method"], float("nan"))
    return rows


def cell(mean: float, half: float) -> str:
    return f"{mean:.1%}" + (f" ± {half:.1%}" if half > 0 else "")


def markdown(rows: list[dict]) -> str:
    env_names = list(dict.fromkeys(r["env"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    found = {(r["env"], r["method"]): r for r in rows}
    lines = []
    for metric, title in (("beta", "beta at the end of training; the paper's StarCraft II value in brackets"),
                          ("win_rate", "test win rate at the end of training")):
        sources = "; ".join(dict.fromkeys(r["source"] for r in rows))
        lines += [f"**{title}** (mean over seeds ± 95% t-interval; each run: {sources})",
                  "", "| method | " + " | ".join(env_names) + " |", "|---" * (len(env_names) + 1) + "|"]
        for method in methods:
            cells = []
            for env in env_names:
                r = found.get((env, method))
                if r is None:
                    cells.append("-")
                    continue
                text = cell(r[metric], r[f"{metric}_ci"])
                if metric == "beta" and not np.isnan(r["paper_beta"]):
                    text += f" ({r['paper_beta']:.2%})"
                cells.append(text)
            lines.append(f"| {label(method)} | " + " | ".join(cells) + " |")
        lines.append("")
    seeds = ", ".join(f"{r['env']} {label(r['method'])} {counted(r['seeds'], 'seed')} to {r['env_steps']:,} steps"
                      for r in rows)
    lines.append(f"Runs: {seeds}.")
    return "\n".join(lines) + "\n"


def short(value: float) -> str:
    return "0" if value == 0 else f"{value:.1%}"


def headline(calibrated: list[dict], own: list[dict], min_seeds: int) -> str:
    """The README's table: a win rate and a beta column per map that has ``min_seeds`` seeds of every
    method; a VBC cell shows the calibrated figure, then its own thresholds' in brackets. Without
    such a map, a sentence that says so."""
    methods = list(dict.fromkeys(r["method"] for r in calibrated))
    found = {(r["env"], r["method"]): r for r in calibrated}
    at_own = {(r["env"], r["method"]): r for r in own}
    env_names = [env for env in dict.fromkeys(r["env"] for r in calibrated)
                 if all(found.get((env, m), {}).get("seeds", 0) >= min_seeds for m in methods)]
    if not env_names:  # a grid just begun: the README says so until a map has its seeds
        return f"No map has {counted(min_seeds, 'seed')} of every method ({', '.join(map(label, methods))}) yet.\n"
    lines = ["| method | " + " | ".join(f"{env} win rate | {env} beta" for env in env_names) + " |",
             "|---" * (2 * len(env_names) + 1) + "|"]
    for method in methods:
        cells = []
        for env in env_names:
            for metric in ("win_rate", "beta"):
                text = short(found[env, method][metric])
                if method in WITH_THRESHOLDS and (env, method) in at_own:
                    text += f" ({short(at_own[env, method][metric])})"
                cells.append(text)
        lines.append(f"| {label(method)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    args = tyro.cli(TableArgs)
    try:
        rows = table(args)
        if args.headline is not None:
            own = rows if args.thresholds == "own" else table(dataclasses.replace(args, thresholds="own"))
            short_table = headline(rows, own, args.headline_seeds)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    text = markdown(rows)
    write_table(text, rows, args.out)
    print(text)
    if args.headline is not None:
        os.makedirs(os.path.dirname(os.path.abspath(args.headline)), exist_ok=True)
        with open(args.headline, "w") as f:
            f.write(short_table)
        print(f"wrote {args.headline}")


if __name__ == "__main__":
    main()
