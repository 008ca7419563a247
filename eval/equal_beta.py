"""Win rate at equal talk: VBC held to a half and a tenth of SchedNet's beta, against SchedNet, on
the same held-out test battles; and win rate against beta per map, every method's test points
with VBC's calibration grid, pooled over seeds.

    python eval/calibrate.py --runs results/grid/runs --envs 3m --schednet-fractions 2 10
    python eval/equal_beta.py --runs results/grid/runs --envs 3m --out results/grid/equal_beta

The paper claims VBC talks 2-10x less than SchedNet at a similar or better win rate. Here each
VBC run's thresholds are chosen on validation battles under the budget beta_S / f (beta_S: the
SchedNet runs' mean final-test beta on that map; eval/calibrate.py's ``schednet / f`` rules), and
its final-test win rate is compared with SchedNet's (Welch's t-test over seeds). Writes
``<out>.csv``/``.md`` (the table) and ``<out>_<env>.png``/``.svg`` (the figure) per env (``eval.runs.file_name``).
"""

from __future__ import annotations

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
from eval.claims import welch_p  # noqa: E402
from eval.runs import METHODS, Run, counted, file_name, find_runs, label, save_figure, write_table  # noqa: E402
from eval.tradeoff import pareto_front  # noqa: E402

VBC_METHODS = ("vbc_vdn", "vbc_qmix")


@dataclass
class EqualBetaArgs:
    """VBC at a fraction of SchedNet's beta against SchedNet, and win rate against beta, per map."""

    runs: tuple[str, ...]
    """folders holding run folders (calibrated with eval/calibrate.py --schednet-fractions ...)"""
    envs: tuple[str, ...] = ()
    """only these envs (default: every env with SchedNet and calibrated VBC runs)"""
    out: str = "figures/equal_beta"
    """output path without extension"""


def summary_row(env: str, method: str, rule: str, tests: list[dict], schednet_win: list[float]) -> dict:
    """One table row: the test figures of ``tests`` (one per seed) over seeds, against SchedNet's win rates."""
    win, beta = [t["win_rate"] for t in tests], [t["beta"] for t in tests]
    stats = vbc.mean_and_se({"win": win, "beta": beta})  # over seeds
    win_mean, win_se, beta_mean, beta_se = stats["win"], stats["win_se"], stats["beta"], stats["beta_se"]
    versus = method != "schednet"
    return {"env": env, "method": method, "rule": rule, "seeds": len(tests), "win_rate": win_mean,
            "win_rate_se": win_se, "beta": beta_mean, "beta_se": beta_se,
            "win_rate_vs_schednet": win_mean - float(np.mean(schednet_win)) if versus else 0.0,
            "welch_p": welch_p(np.array(win), np.array(schednet_win)) if versus else float("nan")}


def table_rows(runs: list[Run], env: str) -> list[dict]:
    """SchedNet's test figures, then each VBC method under each schednet / f budget, on one env."""
    schednet = [r.test for r in runs if r.env == env and r.method == "schednet" and r.test]
    schednet_win = [t["win_rate"] for t in schednet]
    rows = [summary_row(env, "schednet", f"k = {runs_k(runs, env)}", schednet, schednet_win)]
    for method in VBC_METHODS:
        choices = [c["choices"] for r in runs if r.env == env and r.method == method and (c := r.calibration)]
        rules = sorted({rule for c in choices for rule in c if rule.startswith("schednet / ")},
                       key=lambda rule: float(rule.split("/")[1]))
        for rule in rules:
            tests = [c[rule]["test"] for c in choices if rule in c]
            rows.append(summary_row(env, method, f"beta <= {rule}", tests, schednet_win))
    return rows


def runs_k(runs: list[Run], env: str) -> str:
    ks = sorted({r.args.get("schednet_k") for r in runs if r.env == env and r.method == "schednet"})
    return "/".join(str(k) for k in ks)


def markdown(rows: list[dict]) -> str:
    lines = ["| env | method | talks | seeds | test win rate | test beta | win rate - SchedNet's | Welch p |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        diff = "" if r["method"] == "schednet" else f"{r['win_rate_vs_schednet']:+.1%}"
        p = "" if np.isnan(r["welch_p"]) else f"{r['welch_p']:.2f}"
        lines.append(f"| {r['env']} | {label(r['method'])} | {r['rule']} | {r['seeds']} | {r['win_rate']:.1%} ± "
                     f"{r['win_rate_se']:.1%} | {r['beta']:.4f} ± {r['beta_se']:.4f} | {diff} | {p} |")
    return "\n".join(lines) + "\n\nMeans over seeds ± their standard errors, on the held-out test battles.\n"


def plot(runs: list[Run], env: str, out: str) -> None:
    """Every run's final test as a point per method; VBC's calibration grid (validation battles) as
    the mean over seeds per setting, its Pareto front drawn."""
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for i, method in enumerate(METHODS):
        tests = [r.test for r in runs if r.env == env and r.method == method and r.test]
        if tests:
            ax.scatter([t["beta"] for t in tests], [t["win_rate"] for t in tests], s=30, color=f"C{i}",
                       label=f"{label(method)} (final test)", zorder=3)
        if method in VBC_METHODS:
            grids = [c["grid"] for r in runs if r.env == env and r.method == method and (c := r.calibration)]
            if grids and all(len(g) == len(grids[0]) for g in grids):
                beta = np.mean([[row["beta"] for row in g] for g in grids], axis=0)
                win = np.mean([[row["win_rate"] for row in g] for g in grids], axis=0)
                front = pareto_front(win, beta)
                order = np.argsort(beta[front])
                ax.scatter(beta, win, s=8, color=f"C{i}", alpha=0.35)
                ax.step(beta[front][order], win[front][order], where="post", color=f"C{i}", alpha=0.7,
                        label=f"{label(method)} thresholds ({counted(len(grids), 'seed')}, validation)")
    ax.set_xlabel("beta (communication overhead)")
    ax.set_ylabel("win rate")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(f"{env}: win rate against beta", fontsize=9)
    save_figure(fig, out)


def main() -> None:
    args = tyro.cli(EqualBetaArgs)
    runs = find_runs(args.runs)
    envs = args.envs or sorted({r.env for r in runs if r.method == "schednet" and r.test})
    rows, waiting = [], []
    for env in envs:
        # A grid part-way: an env whose SchedNet or calibrated VBC runs have not finished yet waits.
        if not any(r.env == env and r.method == "schednet" and r.test for r in runs):
            waiting.append(f"{env} (no SchedNet run with a final test yet)")
            continue
        if not any(r.env == env and r.method in VBC_METHODS and any(rule.startswith("schednet / ") for rule in
                                                                     (r.calibration or {}).get("choices", {}))
                   for r in runs):
            waiting.append(f"{env} (no VBC run calibrated at SchedNet's beta: eval/calibrate.py --runs ... "
                           "--schednet-fractions 2 10)")
            continue
        rows += table_rows(runs, env)
        plot(runs, env, f"{args.out}_{file_name(env)}")
    text = markdown(rows) if rows else "No map can be compared yet."
    if waiting:
        text += f"\n\nLeft out: {'; '.join(waiting)}.\n"
    write_table(text, rows, args.out)
    print(text)
    print(f"wrote {args.out}.csv, {args.out}.md and {args.out}_<env>.png/.svg")


if __name__ == "__main__":
    main()
