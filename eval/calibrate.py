"""Choose a VBC run's thresholds without peeking: a (delta1, delta2) grid on validation battles,
a stated rule, and the chosen setting's figures on the held-out test battles.

    python eval/calibrate.py --runs results/grid/runs --envs 3m                 # the paper's rule
    python eval/calibrate.py --runs results/grid/runs --envs 3m --beta-budget 0.05 0.01
    python eval/calibrate.py --runs results/grid/runs --envs 3m --schednet-fractions 2 10

Every VBC model (the latest run of each env, method and seed under ``--runs``) plays each setting
of the grid, and the two ends (everyone talks: delta1 = inf, delta2 = -inf; nobody asks: delta1 =
-inf), on ``--validation-episodes`` validation battles (256 on the battles, 64 on the slower particle
worlds: ``VALIDATION_EPISODES``; ``vbc.VALIDATION_SEED``), which neither
training, its evaluations nor the final test play. A rule then picks one setting from those
validation figures alone:

- ``paper``: the lowest beta within one standard error of the best validation win rate among the
  finite settings (by mean return, within its standard error, where no setting wins a battle);
- ``budget B``: the best validation win rate among the settings whose validation beta is at most B
  (lowest beta among equals), for a communication budget no fixed threshold offers.

``--schednet-fractions 2 10`` adds the budgets beta_S / 2 and beta_S / 10 per env, beta_S the mean
final-test beta of the SchedNet runs under ``--runs``: VBC at a half and a tenth of SchedNet's talk
(on an env with no finished SchedNet run yet, those budgets wait).
Only then are the chosen settings played on the ``--test-episodes`` test battles (``vbc.TEST_SEED``,
those of every run's final test). Each run folder gets ``calibration.csv`` (the validation grid) and
``calibration.json`` (the grid, and each rule's choice with its validation and test figures); a
later call reuses them for the same model, grid and battles and only plays what is new.
``--out`` (default ``<first --runs>/calibration``) gets one row per run and rule as CSV and Markdown.
A run folder without model.pt (only seed 1's is committed) is summarized from its calibration.json
where that holds everything asked; anything new needs the model.
"""

from __future__ import annotations

import json
import math
import os
import sys
from dataclasses import dataclass, replace

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import vbc  # noqa: E402
from eval.evaluate import EvalArgs, evaluate_settings  # noqa: E402
from eval.runs import Run, find_runs, is_battle, label, write_rows, write_table  # noqa: E402
from eval.tradeoff import recommend  # noqa: E402

DELTA1_GRID = (0.01, 0.03, 0.06, 0.1, 0.3, 1.0)
DELTA2_GRID = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
# The particle worlds step far slower than the battles (results/paper/README.md): fewer validation episodes.
VALIDATION_EPISODES = {"battles": 256, "particle worlds": 64}
FIGURES = ("win_rate", "win_rate_se", "return", "return_se", "beta", "beta_se", "episode_length")
# What the summary shows of a setting, by is_battle: the battles' win rate; the particle worlds' mean
# return, which the rules rank by there since nobody wins. (figure, its format, what a game is called)
SCORE = {True: ("win_rate", ".1%", "battles"), False: ("return", ".2f", "episodes")}


@dataclass
class CalibrateArgs:
    """Choose each VBC run's thresholds on validation battles and test the choice on held-out ones."""

    runs: tuple[str, ...]
    """folders holding run folders (as eval/run_experiments.py's --run-dir)"""
    envs: tuple[str, ...] = ()
    """only these envs (as the runs name them; default: all)"""
    methods: tuple[str, ...] = ("vbc_vdn", "vbc_qmix")
    """only runs of these methods (VBC runs; others are skipped)"""
    beta_budget: tuple[float, ...] = ()
    """communication budgets B: the best validation win rate with beta at most B, for each"""
    schednet_fractions: tuple[float, ...] = ()
    """budgets beta_S / f per env for each f given, beta_S the SchedNet runs' mean final-test beta"""
    delta1: tuple[float, ...] = DELTA1_GRID
    """request thresholds of the grid"""
    delta2: tuple[float, ...] = DELTA2_GRID
    """reply thresholds of the grid"""
    validation_episodes: int | None = None
    """validation battles per setting (default: VALIDATION_EPISODES, by the kind of env)"""
    test_episodes: int = 256
    """held-out test battles for each chosen setting"""
    out: str | None = None
    """summary path without extension (.csv and .md); default <first --runs>/calibration"""


def validation_episodes(run: Run, args: CalibrateArgs) -> int:
    """--validation-episodes where given, else VALIDATION_EPISODES of the run's kind of env."""
    if args.validation_episodes is not None:
        return args.validation_episodes
    return VALIDATION_EPISODES["battles" if is_battle(run.env) else "particle worlds"]


def model_of(run: Run) -> str:
    """The run's model.pt, or a clear error where the calibration asked for needs one it lacks."""
    path = run.file("model.pt")
    if path is None:
        raise ValueError(f"{run.path} has no model.pt and its calibration.json does not hold what was asked "
                         "(this grid, these battles, these rules): calibrate it where its model is")
    return path


def validation_grid(run: Run, args: CalibrateArgs, cached: dict | None) -> list[dict]:
    """Every setting's validation figures: from ``cached`` (the run's calibration.json) where it
    holds this model on these battles and grid, else played now."""
    spec = validation_spec(run, args)
    if cached is not None and cached.get("validation") == spec:
        return cached["grid"]
    grids = [(args.delta1, args.delta2), ((math.inf,), (-math.inf,)), ((-math.inf,), (math.inf,))]
    rows = []
    for d1s, d2s in grids:
        rows += evaluate_settings(EvalArgs(checkpoint=model_of(run), delta1=tuple(d1s), delta2=tuple(d2s),
                                           episodes=args.validation_episodes, seed=vbc.VALIDATION_SEED))
    return [{"delta1": r["delta1"], "delta2": r["delta2"], **{k: r[k] for k in FIGURES}} for r in rows]


def validation_spec(run: Run, args: CalibrateArgs) -> dict:
    return {"model_env_steps": run.env_steps, "seed": vbc.VALIDATION_SEED, "episodes": args.validation_episodes,
            "delta1": list(args.delta1), "delta2": list(args.delta2)}


def choose_within_budget(rows: list[dict], budget: float) -> int:
    """Index of the setting with the best win rate among those with beta at most ``budget`` (the
    lowest beta among equals; by mean return where none of them wins a battle)."""
    within = [i for i, r in enumerate(rows) if r["beta"] <= budget + 1e-12]
    if not within:
        raise ValueError(f"no setting talks at most beta {budget:g}")
    score = "win_rate" if any(rows[i]["win_rate"] > 0 for i in within) else "return"
    return max(within, key=lambda i: (rows[i][score], -rows[i]["beta"]))


def budgets(runs: list[Run], found: list[Run], args: CalibrateArgs) -> dict[str, dict[str, float]]:
    """Per env of ``runs``, the rules besides the paper's: {rule name: budget}; SchedNet's beta from
    its runs among ``found``."""
    result: dict[str, dict[str, float]] = {}
    for env in sorted({r.env for r in runs}):
        rules = {f"budget {b:g}": b for b in args.beta_budget}
        if args.schednet_fractions:
            tested = [r.test for r in found if r.env == env and r.method == "schednet" and r.test]
            if not tested:  # a grid part-way: the other rules go ahead, these wait for SchedNet's runs
                print(f"no SchedNet run on {env} has its final test yet: its --schednet-fractions budgets wait")
                result[env] = rules
                continue
            beta_s = float(np.mean([t["beta"] for t in tested]))
            rules.update({f"schednet / {f:g}": beta_s / f for f in args.schednet_fractions})
        result[env] = rules
    return result


def calibrate_run(run: Run, rules: dict[str, float], args: CalibrateArgs) -> dict:
    """The run's calibration.json (written to its folder): the validation grid and each rule's choice,
    with the chosen setting's figures on the test battles."""
    path = os.path.join(run.path, "calibration.json")
    cached = None
    if os.path.exists(path):
        with open(path) as f:
            cached = json.load(f)
    rows = validation_grid(run, args, cached)
    tested = {}  # (delta1, delta2): test figures already played for this model
    if cached is not None and cached.get("validation") == validation_spec(run, args):
        tested = {(c["delta1"], c["delta2"]): c["test"] for c in cached["choices"].values()
                  if c["test"]["episodes"] == args.test_episodes}
    choices = {}
    for rule, budget in {"paper": None, **rules}.items():
        index = recommend(rows, args.validation_episodes) if budget is None else choose_within_budget(rows, budget)
        chosen = rows[index]
        setting = (chosen["delta1"], chosen["delta2"])
        if setting not in tested:
            (test,) = evaluate_settings(EvalArgs(checkpoint=model_of(run), delta1=(setting[0],),
                                                 delta2=(setting[1],), episodes=args.test_episodes, seed=vbc.TEST_SEED))
            # Every figure the battles give, the env's own (catches, distance, collisions) too: the tables read them.
            tested[setting] = {"seed": vbc.TEST_SEED, "episodes": args.test_episodes,
                               **{k: v for k, v in test.items() if k not in ("delta1", "delta2")}}
        choices[rule] = {"budget": budget, "delta1": setting[0], "delta2": setting[1],
                         "validation": {k: chosen[k] for k in FIGURES}, "test": tested[setting]}
    result = {"validation": validation_spec(run, args), "grid": rows, "choices": choices}
    with open(path + ".tmp", "w") as f:
        json.dump(result, f, indent=2)  # json writes inf as Infinity and reads it back
    os.replace(path + ".tmp", path)
    write_rows(rows, os.path.join(run.path, "calibration.csv"))
    return result


def calibrate(args: CalibrateArgs) -> list[dict]:
    """Calibrate every VBC run under ``args.runs``; one summary row per run and rule."""
    for name in ("validation_episodes", "test_episodes"):
        if getattr(args, name) is not None and getattr(args, name) < 2:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 2 (a standard error needs two battles)")
    for value in (*args.beta_budget, *args.schednet_fractions):
        if not value > 0 or not math.isfinite(value):
            raise ValueError(f"--beta-budget and --schednet-fractions take finite numbers > 0, got {value}")
    if any(math.isnan(d) or math.isinf(d) for d in (*args.delta1, *args.delta2)) or not args.delta1 or not args.delta2:
        raise ValueError("--delta1 and --delta2 take one or more finite numbers (the grid adds both ends itself)")
    found = find_runs(args.runs)
    # Final models only: a run still training (no final test yet) is calibrated once it has finished.
    runs = [r for r in found if r.method in args.methods and (not args.envs or r.env in args.envs)
            and vbc.COMMS.get(r.args.get("comm"), vbc.COMMS["none"]).thresholds and r.tested]
    if not runs:
        raise ValueError(f"no VBC runs of {', '.join(args.methods)} under {', '.join(args.runs)}"
                         + (f" on {', '.join(args.envs)}" if args.envs else ""))
    rules = budgets(runs, found, args)
    summary = []
    for i, run in enumerate(runs, 1):
        settings = len(args.delta1) * len(args.delta2) + 2
        run_args = replace(args, validation_episodes=validation_episodes(run, args))
        print(f"[{i}/{len(runs)}] {run.env} {label(run.method)} seed {run.seed}: {settings} settings on "
              f"{run_args.validation_episodes} validation battles", flush=True)
        result = calibrate_run(run, rules[run.env], run_args)
        for rule, c in result["choices"].items():
            v, t = c["validation"], c["test"]
            summary.append({"env": run.env, "method": run.method, "seed": run.seed, "rule": rule, "budget": c["budget"],
                            "delta1": c["delta1"], "delta2": c["delta2"], "validation_win_rate": v["win_rate"],
                            "validation_return": v["return"], "validation_beta": v["beta"],
                            "test_win_rate": t["win_rate"], "test_win_rate_se": t["win_rate_se"],
                            "test_return": t["return"], "test_return_se": t["return_se"], "test_beta": t["beta"],
                            "test_beta_se": t["beta_se"]})
            score, spec, _ = SCORE[is_battle(run.env)]
            name = score.replace("_", " ")
            print(f"    {rule:<18} delta1 {c['delta1']:<6g} delta2 {c['delta2']:<8g} "
                  f"validation {name} {v[score]:>6{spec}} beta {v['beta']:.4f}  ->  "
                  f"test {name} {t[score]:>6{spec}} +- {t[f'{score}_se']:{spec}}  beta {t['beta']:.4f}", flush=True)
    return summary


def over_seeds(summary: list[dict]) -> list[dict]:
    """The summary's test figures per (env, method, rule): means over seeds with their standard errors."""
    groups: dict[tuple, list[dict]] = {}
    for r in summary:
        groups.setdefault((r["env"], r["method"], r["rule"]), []).append(r)
    rows = []
    for (env, method, rule), runs in groups.items():
        row = {"env": env, "method": method, "rule": rule, "seeds": len(runs)}
        figures = ("test_win_rate", "test_return", "test_beta")
        row.update(vbc.mean_and_se({key: [r[key] for r in runs] for key in figures}))
        rows.append(row)
    return rows


def markdown(summary: list[dict]) -> str:
    """Over seeds, then each run; the battles by win rate, the particle worlds (nobody wins) by return,
    the figure the rules rank by there."""
    lines = []
    kinds = {True: "battles", False: "particle worlds: the mean return per episode, as the rules rank"}
    for battles, kind in kinds.items():
        rows = [r for r in summary if is_battle(r["env"]) == battles]
        if not rows:
            continue
        score, spec, games = SCORE[battles]
        name = score.replace("_", " ")
        lines += [f"**Over seeds, {kind}** (means ± standard errors over seeds, on the held-out test {games})", "",
                  f"| env | method | rule | seeds | test {name} | test beta |", "|---|---|---|---|---|---|"]
        for r in over_seeds(rows):
            lines.append(f"| {r['env']} | {label(r['method'])} | {r['rule']} | {r['seeds']} | "
                         f"{r[f'test_{score}']:{spec}} ± {r[f'test_{score}_se']:{spec}} | "
                         f"{r['test_beta']:.4f} ± {r['test_beta_se']:.4f} |")
        lines += ["", f"**Each run** (validation: the {games} the rule chose on; test: the held-out {games}, ± the "
                  "standard error over them)", ""]
        lines += [f"| env | method | seed | rule | delta1 | delta2 | validation {name} | validation beta | test {name} "
                  "| test beta |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['env']} | {label(r['method'])} | {r['seed']} | {r['rule']} | {r['delta1']:g} | "
                         f"{r['delta2']:g} | {r[f'validation_{score}']:{spec}} | {r['validation_beta']:.4f} | "
                         f"{r[f'test_{score}']:{spec}} ± {r[f'test_{score}_se']:{spec}} | {r['test_beta']:.4f} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    args = tyro.cli(CalibrateArgs)
    try:
        summary = calibrate(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    out = args.out or os.path.join(args.runs[0], "calibration")
    write_table(markdown(summary), summary, out)
    print(f"wrote {out}.csv and {out}.md")


if __name__ == "__main__":
    main()
