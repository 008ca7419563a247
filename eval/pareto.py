"""The delta1 x delta2 trade-off per map, pooled over seeds: each threshold setting's validation win
rate and beta averaged over the seeds' calibration grids, the Pareto front marked, for VBC+VDN and
VBC+QMIX.

    python eval/calibrate.py --runs results/fidelity_3m/runs --envs 3m
    python eval/pareto.py --runs results/fidelity_3m/runs --out results/fidelity_3m/pareto

Reads each VBC run's calibration.json (eval/calibrate.py: the grid on validation battles, plus the two
ends, everyone talking and nobody asking); a setting counts where every seed's grid has it. A point is
on the front when no other setting of the method talks at most as much and wins at least as often,
one of the two strictly (eval/tradeoff.py's pareto_front). Writes ``<out>.csv`` (env, method, delta1,
delta2, seeds, the means and their standard errors over seeds, pareto) and ``<out>_<env>.png``/``.svg``.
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

from eval.runs import METHODS, counted, file_name, find_runs, label, save_figure, write_rows  # noqa: E402
from eval.tradeoff import pareto_front  # noqa: E402

VBC_METHODS = ("vbc_vdn", "vbc_qmix")
COLORS = {m: f"C{i}" for i, m in enumerate(METHODS)}


@dataclass
class ParetoArgs:
    """Win rate against beta over the calibration grids, pooled over seeds, Pareto front marked, per map."""

    runs: tuple[str, ...]
    """folders holding run folders (VBC runs calibrated with eval/calibrate.py)"""
    envs: tuple[str, ...] = ()
    """only these envs (as the runs name them; default: every env with calibrated VBC runs)"""
    methods: tuple[str, ...] = VBC_METHODS
    """VBC methods to draw"""
    out: str = "figures/pareto"
    """output path without extension (.csv, and _<env>.png/.svg per env)"""


def pooled_grid(grids: list[list[dict]]) -> list[dict]:
    """The settings every grid has, in the first grid's order, each with the mean over grids (seeds) of
    its win rate and beta and their standard errors over seeds (0 for one seed), and its Pareto mark."""
    common = [(g["delta1"], g["delta2"]) for g in grids[0]
              if all(any((h["delta1"], h["delta2"]) == (g["delta1"], g["delta2"]) for h in grid) for grid in grids)]
    rows = []
    for setting in common:
        found = [next(h for h in grid if (h["delta1"], h["delta2"]) == setting) for grid in grids]
        row = {"delta1": setting[0], "delta2": setting[1], "seeds": len(grids)}
        for key in ("win_rate", "beta"):
            values = np.array([h[key] for h in found], float)
            row[key] = float(values.mean())
            row[f"{key}_se"] = float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) > 1 else 0.0
        rows.append(row)
    if rows:
        front = pareto_front(np.array([r["win_rate"] for r in rows]), np.array([r["beta"] for r in rows]))
        for row, on_front in zip(rows, front, strict=True):
            row["pareto"] = bool(on_front)
    return rows


def pareto(args: ParetoArgs) -> list[dict]:
    """One row per (env, method, setting) of the pooled grids."""
    unknown = [m for m in args.methods if m not in VBC_METHODS]
    if unknown or not args.methods:
        raise ValueError(f"--methods takes VBC methods: {', '.join(VBC_METHODS)}; got {', '.join(unknown) or 'none'}")
    runs = [r for r in find_runs(args.runs) if r.method in args.methods and (not args.envs or r.env in args.envs)]
    calibrated = [(r, c) for r in runs if (c := r.calibration) is not None]
    # A map whose VBC runs have not started yet (a grid under way) has no trade-off to draw yet.
    envs = [env for env in args.envs if any(r.env == env for r in runs)] or list(args.envs) or \
        list(dict.fromkeys(r.env for r, _ in calibrated))
    if not calibrated or any(all(r.env != env for r, _ in calibrated) for env in envs):
        missing = [env for env in envs if all(r.env != env for r, _ in calibrated)] or ["any env"]
        raise ValueError(f"no calibrated run of {', '.join(args.methods)} on {', '.join(missing)} under "
                         f"{', '.join(args.runs)}: run eval/calibrate.py --runs ... first")
    rows = []
    for env in envs:
        for method in args.methods:
            found = [(r, c) for r, c in calibrated if r.env == env and r.method == method]
            if not found:
                continue
            battles = {(c["validation"]["seed"], c["validation"]["episodes"]) for _, c in found}
            if len(battles) > 1:
                raise ValueError(f"the calibrations of {label(method)} on {env} played different validation battles "
                                 f"(seed, episodes: {sorted(battles)}); rerun eval/calibrate.py with one "
                                 "--validation-episodes")
            (seed, episodes), = battles
            rows += [{"env": env, "method": method, **row, "validation_seed": seed, "validation_episodes": episodes}
                     for row in pooled_grid([c["grid"] for _, c in found])]
    return rows


def end_name(row: dict) -> str | None:
    """'full' or 'none' for the grid's two ends, None for a threshold setting."""
    if math.isinf(row["delta1"]):
        return "full" if row["delta1"] > 0 else "none"
    return None


def plot(rows: list[dict], env: str, out: str) -> None:
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for method in dict.fromkeys(r["method"] for r in rows if r["env"] == env):
        part = [r for r in rows if r["env"] == env and r["method"] == method]
        color = COLORS[method]
        ax.scatter([r["beta"] for r in part], [r["win_rate"] for r in part], s=12, color=color, alpha=0.35)
        front = sorted((r for r in part if r["pareto"]), key=lambda r: r["beta"])
        ax.step([r["beta"] for r in front], [r["win_rate"] for r in front], where="post", color=color,
                label=f"{label(method)}: Pareto front ({counted(part[0]['seeds'], 'seed')})")
        ax.scatter([r["beta"] for r in front], [r["win_rate"] for r in front], s=28, color=color, zorder=3)
        for r in part:
            if end_name(r):
                ax.annotate(end_name(r), (r["beta"], r["win_rate"]), textcoords="offset points", xytext=(4, 4),
                            fontsize=7, color=color)
    episodes = sorted({r["validation_episodes"] for r in rows if r["env"] == env})
    ax.set_xlabel("beta (communication overhead)")
    ax.set_ylabel("validation win rate")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(f"{env}: (delta1, delta2) settings, mean over seeds of {'/'.join(map(str, episodes))} validation "
                 "battles each", fontsize=9)
    save_figure(fig, out)


def main() -> None:
    args = tyro.cli(ParetoArgs)
    try:
        rows = pareto(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    for env in dict.fromkeys(r["env"] for r in rows):
        plot(rows, env, f"{args.out}_{file_name(env)}")
        for r in rows:
            if r["env"] == env and r["pareto"]:
                print(f"{env:<12} {label(r['method']):<9} delta1 {r['delta1']:<6g} delta2 {r['delta2']:<8g} "
                      f"win {r['win_rate']:6.1%}  beta {r['beta']:.4f}  ({counted(r['seeds'], 'seed')})")
    write_rows(rows, args.out + ".csv")
    print(f"wrote {args.out}.csv and {args.out}_<env>.png/.svg")


if __name__ == "__main__":
    main()
