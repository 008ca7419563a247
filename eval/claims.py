"""The paper's claims, tested on run folders: one verdict per claim and scenario, with the numbers.

    python eval/claims.py --runs results/grid/runs --envs 3m 3s_vs_4z 2s3z --out figures/claims

The claims (the paper's section 5 and Table 2):

1. *communication helps*: the methods that communicate (VBC+VDN, VBC+QMIX, FC, SchedNet) win more
   than those that do not (VDN, QMIX): every pair, and the two groups pooled;
2. *VBC beats SchedNet*: VBC+VDN and VBC+QMIX each win more than SchedNet;
3. *VBC matches full communication*: VBC's win rate against FC's, and how many fewer pairs talk;
4. *VBC's beta is 2-10x lower than SchedNet's*: SchedNet's beta over VBC's.

Each run gives its final test (test.json, on the held-out battles) or, without one, the mean of
its last ``--last`` evaluations, as the beta table does, at the budget every run of the scenario
reached: a run trained further (for tuning, say) is compared at the others' budget, by the mean
of its last evaluations up to it. Win rates are compared by Welch's t-test on those per-seed values
(two-sided; scipy.stats.ttest_ind with unequal variances): a claim "holds" where the difference
has the claimed sign and p < ``--alpha``, "leans" where it has that sign but p does not reach
alpha, "leans against" where it has the other sign and p does not reach alpha, and "fails" where
it has the other sign and p does. Matching FC (claim 3) is a non-inferiority test: the claim is
that VBC's win rate exceeds FC's less ``--match-margin`` (10 points), tested by Welch's test of
VBC's values plus the margin against FC's, with the same verdicts; its beta column says at what
cost. (Not being significantly below FC is no evidence of a match with a few seeds.) The beta
claim (4) is that SchedNet's beta is at least twice VBC's: Welch's test of SchedNet's per-seed
betas against twice VBC's, with the same verdicts, beside the ratio of the means. A scenario
whose runs allow no comparison (one side missing, as while a grid is under way) gets one row with
the verdict "untestable", and a comparison with one seed on a side the verdict "untested: one
seed". Writes
``<out>.md`` and ``<out>.csv``.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from typing import Literal

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from eval.runs import counted, end_of_training, final_values, find_runs, group, label, with_thresholds, write_table  # noqa: E402

COMMUNICATING = ("vbc_vdn", "vbc_qmix", "fc", "schednet")
SILENT = ("vdn", "qmix")
VBC = ("vbc_vdn", "vbc_qmix")


@dataclass
class ClaimsArgs:
    """Test the paper's claims on run folders: Welch's t-test on per-seed end-of-training win rates."""

    runs: tuple[str, ...] = ("runs",)
    """folders holding run folders"""
    thresholds: Literal["own", "calibrated"] = "own"
    """VBC's final test at its own thresholds (args.json) or at those eval/calibrate.py's paper rule chose
    (calibrated: from each run's calibration.json)"""
    out: str = "figures/claims"
    """output path without extension (.md and .csv are written)"""
    last: int = 5
    """evaluations at the end of each run that are averaged"""
    envs: tuple[str, ...] = ()
    """scenarios to test (default: every env found)"""
    metric: str = "win_rate"
    """the column compared in claims 1-3 (return where nothing is won, e.g. navigation)"""
    alpha: float = 0.05
    """significance level of the tests"""
    match_margin: float = 0.1
    """claim 3's margin, in the metric's units: VBC matches FC where it wins more than FC less this"""


UNTESTED = "untested: one seed"


def welch_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided p-value of Welch's t-test; nan with fewer than two values a side or no spread."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2 or (np.var(a) == 0 and np.var(b) == 0):
        return float("nan")
    return float(stats.ttest_ind(a, b, equal_var=False).pvalue)


def verdict(difference: float, p: float, alpha: float) -> str:
    """The verdict on a claim that ``difference`` > 0 (see the module's docstring); p may be nan."""
    significant = p < alpha  # False for nan: one seed a side gives no test
    if difference > 0:
        return "holds" if significant else "leans"
    return "fails" if significant else "leans against"


def compare(env: str, claim: str, name_a: str, a: np.ndarray, name_b: str, b: np.ndarray, alpha: float,
            margin: float = 0.0) -> dict:
    """The row testing the claim that a's mean exceeds b's less ``margin`` (0: that a beats b)."""
    difference = float(a.mean() - b.mean())
    p = welch_p(a + margin, b)
    # One seed a side is no test at all (a grid part-way): no verdict, not even a lean.
    tested = verdict(difference + margin, p, alpha) if min(len(a), len(b)) >= 2 else UNTESTED
    return {"env": env, "claim": claim, "a": name_a, "b": name_b, "a_mean": float(a.mean()),
            "b_mean": float(b.mean()), "difference": difference, "margin": margin, "p": p, "seeds_a": len(a),
            "seeds_b": len(b), "verdict": tested}


def claims(args: ClaimsArgs) -> list[dict]:
    """One row per comparison: the scenario, the claim, the two sides' means, the p-value, the verdict."""
    if args.last < 1:
        raise ValueError(f"--last must be >= 1, got {args.last}")
    if not 0.0 < args.alpha < 1.0:
        raise ValueError(f"--alpha must lie between 0 and 1, got {args.alpha}")
    if args.match_margin < 0:
        raise ValueError(f"--match-margin must be >= 0, got {args.match_margin}")
    runs = [r for r in with_thresholds(find_runs(args.runs), args.thresholds) if not args.envs or r.env in args.envs]
    if not runs:
        raise ValueError(f"no run folders found in {', '.join(args.runs)}")
    missing = [r.path for r in runs if args.metric not in r.metrics]
    if missing:
        raise ValueError(f"metric {args.metric!r} is not in the metrics.csv of {missing[0]}")
    rows = []
    for env, by_method in group(runs, args.envs).items():
        env_rows = []
        budget = min(r.env_steps for method_runs in by_method.values() for r in method_runs)
        ends = {m: final_values(rs, args.metric, args.last, budget) for m, rs in by_method.items()}
        betas = {m: final_values(rs, "beta", args.last, budget) for m, rs in by_method.items()}
        talking = [m for m in COMMUNICATING if m in ends]
        silent = [m for m in SILENT if m in ends]
        for a in talking:
            for b in silent:
                env_rows.append(compare(env, "1 communication helps", a, ends[a], b, ends[b], args.alpha))
        if talking and silent:
            env_rows.append(compare(env, "1 communication helps", "+".join(talking),
                                    np.concatenate([ends[m] for m in talking]), "+".join(silent),
                                    np.concatenate([ends[m] for m in silent]), args.alpha))
        for a in VBC:
            if a in ends and "schednet" in ends:
                env_rows.append(compare(env, "2 VBC beats SchedNet", a, ends[a], "schednet", ends["schednet"],
                                        args.alpha))
        for a in VBC:
            if a in ends and "fc" in ends:
                row = compare(env, "3 VBC matches FC", a, ends[a], "fc", ends["fc"], args.alpha, args.match_margin)
                row["beta_a"], row["beta_b"] = float(betas[a].mean()), float(betas["fc"].mean())
                env_rows.append(row)
        for a in VBC:
            if a in betas and "schednet" in betas:
                vbc, sched = betas[a], betas["schednet"]
                ratio = float(sched.mean() / vbc.mean()) if vbc.mean() > 0 else math.inf
                # At least 2x below: SchedNet's betas against twice VBC's, Welch-tested like the win rates.
                tested = compare(env, "4 beta 2-10x below SchedNet's", "schednet", sched, a, 2 * vbc, args.alpha)
                env_rows.append({"env": env, "claim": tested["claim"], "a": a, "b": "schednet",
                                 "beta_a": float(vbc.mean()), "beta_b": float(sched.mean()), "ratio": ratio,
                                 "p": tested["p"], "seeds_a": len(vbc), "seeds_b": len(sched),
                                 "verdict": tested["verdict"]})
        if not env_rows:  # e.g. a scenario whose grid is under way: say so rather than print nothing
            env_rows.append({"env": env, "claim": "none testable", "a": "+".join(by_method), "b": "",
                             "seeds_a": sum(len(rs) for rs in by_method.values()), "seeds_b": 0,
                             "verdict": "untestable"})
        source = end_of_training([r for rs in by_method.values() for r in rs], args.last, args.metric, budget)
        rows += [{**row, "env_steps": budget, "source": source} for row in env_rows]
    return rows


def side(name: str) -> str:
    return " + ".join(label(m) for m in name.split("+"))


def markdown(rows: list[dict], args: ClaimsArgs) -> str:
    what = "win rate" if args.metric == "win_rate" else args.metric
    margin = f"{args.match_margin * 100:g} points" if args.metric == "win_rate" else f"{args.match_margin:g}"
    lines = [f"**The paper's claims** ({what} at the scenario's common budget; Welch's t-test, two-sided, "
             f"alpha {args.alpha}; claim 3 tests that VBC's {what} exceeds FC's less {margin}, claim 4 that "
             "SchedNet's beta exceeds twice VBC's)", ""]
    for env in dict.fromkeys(r["env"] for r in rows):
        env_rows = [r for r in rows if r["env"] == env]
        if env_rows[0]["verdict"] == "untestable":
            lines += [f"*{env}* ({env_rows[0]['env_steps']:,} steps): no claim can be tested with runs of "
                      f"{side(env_rows[0]['a'])} only; each claim compares a method that talks with one that does not, "
                      "or VBC with SchedNet or FC", ""]
            continue
        lines += [f"*{env}* ({env_rows[0]['env_steps']:,} steps; each run: {env_rows[0]['source']})", "",
                  f"| claim | comparison | {what} | p | beta | verdict |", "|---|---|---|---|---|---|"]
        for r in env_rows:
            comparison = f"{side(r['a'])} vs {side(r['b'])} ({r['seeds_a']} vs {counted(r['seeds_b'], 'seed')})"
            p = "-" if math.isnan(r["p"]) else f"{r['p']:.3f}"
            if "ratio" in r:
                numbers = ""
                beta = f"{r['beta_a']:.1%} vs {r['beta_b']:.1%}: {r['ratio']:.1f}x"
            else:
                fmt = (lambda v: f"{v:.1%}") if args.metric == "win_rate" else (lambda v: f"{v:.3g}")
                numbers = f"{fmt(r['a_mean'])} vs {fmt(r['b_mean'])}"
                beta = f"{r['beta_a']:.1%} vs {r['beta_b']:.1%}" if "beta_a" in r else ""
            lines.append(f"| {r['claim']} | {comparison} | {numbers} | {p} | {beta} | {r['verdict']} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    args = tyro.cli(ClaimsArgs)
    try:
        rows = claims(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    text = markdown(rows, args)
    write_table(text, rows, args.out)
    print(text)


if __name__ == "__main__":
    main()
