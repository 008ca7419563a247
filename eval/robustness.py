"""Win rate with messages lost on the way: VBC+VDN, VBC+QMIX, FC and SchedNet on the held-out test
battles, each message dropped with probability p.

    python eval/robustness.py --runs results/fidelity_3m/runs --envs 3m --out results/fidelity_3m/robustness
    python eval/robustness.py --runs results/grid/runs --drop-probs 0.1 0.3 0.5

What is lost: wrappers/comm_counter.py drops every sent (sender, receiver) message on its own with
probability p, for all three protocols alike (a VBC reply, each receiver's copy of an FC or SchedNet
broadcast); VBC's one-bit requests always arrive, and a lost message still counts in beta.

Each run's final model (model.pt) plays ``--episodes`` test battles (``vbc.TEST_SEED``, those of
test.json) at each ``--drop-probs`` p. A VBC run plays at the thresholds eval/calibrate.py's paper
rule chose (calibration.json) where it has one, else at its own (args.json); the table says which.
Drop 0 is the run's final test (test.json, or the calibrated choice's test figures) where that
played the same battles, else it is played too. Results are kept per run in ``robustness.json``
(keyed by drop, battles, seed, thresholds and the model's env steps), so a rerun plays only what is
missing, and a run without model.pt (only seed 1's are committed) still counts where its file holds
the results asked for. Writes ``<out>.md`` and ``<out>.csv`` (per env and method: mean over seeds
with a 95% t-interval of the win rate at each drop, and the loss in points against drop 0) and
``<out>_runs.csv`` (each run's figures).
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass

import numpy as np
import tyro
from tqdm import tqdm

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import vbc  # noqa: E402
from eval.evaluate import EvalArgs, evaluate_settings  # noqa: E402
from eval.runs import Run, find_runs, label, mean_ci, write_rows, write_table  # noqa: E402

# The methods whose agents send messages, hence can lose them.
TALKING = tuple(m.name for m in vbc.METHODS if vbc.COMMS[m.comm].sends)
FIGURES = ("win_rate", "win_rate_se", "return", "return_se", "beta", "beta_se", "episode_length")
CALIBRATED, OWN = "calibrated (paper's rule)", "own (args.json)"


@dataclass
class RobustnessArgs:
    """Test win rate and beta of the talking methods with each message lost with probability p."""

    runs: tuple[str, ...]
    """folders holding run folders"""
    envs: tuple[str, ...] = ()
    """only these envs (as the runs name them; default: all)"""
    methods: tuple[str, ...] = TALKING
    """methods that talk (runs of others are skipped)"""
    drop_probs: tuple[float, ...] = (0.1, 0.3)
    """probabilities that a message is lost (drop 0 is always in the table)"""
    episodes: int = 256
    """test battles per drop probability (256: those of test.json)"""
    seed: int = vbc.TEST_SEED
    """seed of the battles (default: the held-out test battles of every run's final test)"""
    out: str = "figures/robustness"
    """output path without extension (.md, .csv and _runs.csv are written)"""


@dataclass(frozen=True)
class Setting:
    """What a run plays at: its thresholds (None for FC and SchedNet) and where they come from."""

    delta1: float | None
    delta2: float | None
    source: str


def read_json(path: str | None) -> dict | None:
    if path is None:
        return None
    with open(path) as f:
        return json.load(f)


def setting_of(run: Run) -> Setting:
    """The paper rule's calibrated thresholds of a VBC run where calibration.json has them for this
    model, else the run's own; no thresholds for the other methods."""
    if not vbc.COMMS[run.args["comm"]].thresholds:
        return Setting(None, None, "-")
    calibration = run.calibration
    if calibration is not None and "paper" in calibration["choices"]:
        steps = calibration["validation"]["model_env_steps"]
        if steps != run.env_steps:
            raise ValueError(f"{run.path}: calibration.json is of the model at {steps:,} env steps, the run's is at "
                             f"{run.env_steps:,}; rerun eval/calibrate.py on it")
        choice = calibration["choices"]["paper"]
        return Setting(choice["delta1"], choice["delta2"], CALIBRATED)
    return Setting(run.args["delta1"], run.args["delta2"], OWN)


def key(drop_prob: float, episodes: int, seed: int, setting: Setting, model_env_steps: int) -> dict:
    return {"drop_prob": drop_prob, "episodes": episodes, "seed": seed, "delta1": setting.delta1,
            "delta2": setting.delta2, "model_env_steps": model_env_steps}


def final_test(run: Run, setting: Setting, episodes: int, seed: int) -> dict | None:
    """The figures of drop 0 already played on these battles at this setting: the calibrated
    choice's test, or test.json (of a run trained at its own thresholds); None where they are not."""
    if setting.source == CALIBRATED:
        test = run.calibration["choices"]["paper"]["test"]
    else:
        test = run.test
        if test is None or test["env_steps"] != run.env_steps:
            return None
        if test.get("delta1", setting.delta1) != setting.delta1 or test.get("delta2", setting.delta2) != setting.delta2:
            return None
    if test.get("episodes") != episodes or test.get("seed", vbc.TEST_SEED) != seed:
        return None
    return {k: test[k] for k in FIGURES}


def play(run: Run, setting: Setting, drop_prob: float, episodes: int, seed: int) -> dict:
    """The run's model.pt at ``setting`` on the battles, each message lost with probability ``drop_prob``."""
    thresholds = {} if setting.delta1 is None else {"delta1": (setting.delta1,), "delta2": (setting.delta2,)}
    (result,) = evaluate_settings(EvalArgs(checkpoint=run.file("model.pt"), episodes=episodes, seed=seed,
                                           drop_prob=drop_prob, **thresholds))
    return {k: result[k] for k in FIGURES}


def check(args: RobustnessArgs) -> None:
    unknown = [m for m in args.methods if m not in TALKING]
    if unknown or not args.methods:
        raise ValueError(f"--methods takes methods that talk: {', '.join(TALKING)}; got {', '.join(unknown) or 'none'}")
    if not args.drop_probs:
        raise ValueError("--drop-probs takes one or more probabilities in (0, 1]")
    for p in args.drop_probs:
        if not 0.0 < p <= 1.0:
            raise ValueError(f"--drop-probs take probabilities in (0, 1] (drop 0 is always in the table), got {p:g}")
    if args.episodes < 2:
        raise ValueError(f"--episodes must be >= 2 (a standard error needs two battles), got {args.episodes}")


def robustness(args: RobustnessArgs) -> tuple[list[dict], list[str]]:
    """One row per run with its figures at drop 0 and each ``--drop-probs``, playing (and caching in
    its robustness.json) what no file holds yet; and the runs left out (no model.pt, nothing cached)."""
    check(args)
    # Final models only: a run still training (no final test yet) joins when it has finished.
    runs = [r for r in find_runs(args.runs) if r.method in args.methods and (not args.envs or r.env in args.envs)
            and r.tested]
    if not runs:
        raise ValueError(f"no runs of {', '.join(args.methods)} under {', '.join(args.runs)}"
                         + (f" on {', '.join(args.envs)}" if args.envs else ""))
    drops = (0.0, *dict.fromkeys(args.drop_probs))
    plans = []  # per run: (run, setting, cached entries, {drop: figures or None to play})
    for run in runs:
        setting = setting_of(run)
        stored = read_json(run.file("robustness.json")) or {"results": []}
        # Entries of an earlier model are dropped: its model.pt has been overwritten.
        cached = [e for e in stored["results"] if e["model_env_steps"] == run.env_steps]
        found = {}
        for drop in drops:
            wanted = key(drop, args.episodes, args.seed, setting, run.env_steps)
            entry = next((e for e in cached if {k: e[k] for k in wanted} == wanted), None)
            found[drop] = {k: entry[k] for k in FIGURES} if entry else None
        if found[0.0] is None:
            found[0.0] = final_test(run, setting, args.episodes, args.seed)
        plans.append((run, setting, cached, found))
    playable = [p[0].file("model.pt") is not None or None not in p[3].values() for p in plans]
    left_out = [f"{r.env} {label(r.method)} seed {r.seed}" for (r, *_), ok in zip(plans, playable, strict=True)
                if not ok]
    plans = [p for p, ok in zip(plans, playable, strict=True) if ok]
    todo = sum(v is None for p in plans for v in p[3].values())
    rows = []
    with tqdm(total=todo, desc=f"robustness: settings of {args.episodes} battles", unit="setting",
              disable=todo == 0) as bar:
        for run, setting, cached, found in plans:
            for drop, figures in found.items():
                if figures is None:
                    bar.set_postfix_str(f"{run.env} {label(run.method)} seed {run.seed} drop {drop:g}")
                    found[drop] = play(run, setting, drop, args.episodes, args.seed)
                    cached.append({**key(drop, args.episodes, args.seed, setting, run.env_steps), **found[drop]})
                    save(run, cached)
                    bar.update()
            rows.append(run_row(run, setting, found))
    return rows, left_out


def save(run: Run, entries: list[dict]) -> None:
    path = os.path.join(run.path, "robustness.json")
    with open(path + ".tmp", "w") as f:
        json.dump({"results": entries}, f, indent=2)
    os.replace(path + ".tmp", path)


def run_row(run: Run, setting: Setting, found: dict[float, dict]) -> dict:
    row = {"env": run.env, "method": run.method, "seed": run.seed, "env_steps": run.env_steps,
           "thresholds": setting.source, "delta1": setting.delta1, "delta2": setting.delta2}
    for drop, figures in found.items():
        for k in ("win_rate", "win_rate_se", "beta"):
            row[f"{k}_drop_{drop:g}"] = figures[k]
    return row


def summary(rows: list[dict], drops: tuple[float, ...]) -> list[dict]:
    """Per env and method: means over seeds with their 95% t half-widths of the win rate and beta at
    each drop, and of each seed's loss in points (win rate at drop 0 minus at drop p, times 100)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["env"], r["method"]), []).append(r)
    table = []
    for (env, method), seeds in groups.items():
        sources = sorted({r["thresholds"] for r in seeds})
        row = {"env": env, "method": method, "seeds": len(seeds), "env_steps": min(r["env_steps"] for r in seeds),
               "thresholds": sources[0] if len(sources) == 1 else " / ".join(
                   f"{s}: {sum(r['thresholds'] == s for r in seeds)}" for s in sources)}
        win0 = np.array([r["win_rate_drop_0"] for r in seeds])
        for drop in drops:
            for k in ("win_rate", "beta"):
                mean, _, high = mean_ci(np.array([r[f"{k}_drop_{drop:g}"] for r in seeds]))
                row[f"{k}_drop_{drop:g}"], row[f"{k}_drop_{drop:g}_ci"] = float(mean), float(high - mean)
            if drop > 0:
                mean, _, high = mean_ci(100 * (win0 - np.array([r[f"win_rate_drop_{drop:g}"] for r in seeds])))
                row[f"loss_points_{drop:g}"], row[f"loss_points_{drop:g}_ci"] = float(mean), float(high - mean)
        table.append(row)
    return table


def markdown(table: list[dict], drops: tuple[float, ...], args: RobustnessArgs, left_out: list[str]) -> str:
    lost = tuple(d for d in drops if d > 0)
    lines = [f"**Test win rate with messages lost** ({args.episodes} test battles, seed {args.seed}, the final model; "
             "mean over seeds ± 95% t-interval; loss: win rate at drop 0 minus at drop p, in points)", "",
             "| env | method | seeds | VBC thresholds | " + " | ".join(f"win rate, drop {d:g}" for d in drops) + " | "
             + " | ".join(f"loss at {d:g}" for d in lost) + " | " + " | ".join(f"beta, drop {d:g}" for d in drops)
             + " |", "|---" * (4 + 2 * len(drops) + len(lost)) + "|"]
    for r in table:
        spread = r["seeds"] > 1  # one seed has no interval
        wins = [f"{r[f'win_rate_drop_{d:g}']:.1%}" + (f" ± {r[f'win_rate_drop_{d:g}_ci']:.1%}" if spread else "")
                for d in drops]
        losses = [f"{r[f'loss_points_{d:g}']:+.1f}" + (f" ± {r[f'loss_points_{d:g}_ci']:.1f}" if spread else "")
                  for d in lost]
        betas = [f"{r[f'beta_drop_{d:g}']:.3f}" for d in drops]
        lines.append(f"| {r['env']} | {label(r['method'])} | {r['seeds']} | {r['thresholds']} | " + " | ".join(wins)
                     + " | " + " | ".join(losses) + " | " + " | ".join(betas) + " |")
    lines += ["", "Each sent message (a VBC reply, each receiver's copy of an FC or SchedNet broadcast) is lost on its "
              "own with probability p; VBC's requests always arrive; beta counts messages sent, lost or not. Drop 0 is "
              "each run's final test (test.json, or the calibrated choice's test) where it played these battles."]
    if left_out:
        lines += ["", f"Left out, with neither model.pt nor these results in robustness.json: {', '.join(left_out)}"]
    return "\n".join(lines) + "\n"


def main() -> None:
    args = tyro.cli(RobustnessArgs)
    try:
        rows, left_out = robustness(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    if not rows:
        raise SystemExit("error: no run has model.pt or these results in its robustness.json: "
                         f"{', '.join(left_out)}")
    drops = (0.0, *dict.fromkeys(args.drop_probs))
    table = summary(rows, drops)
    text = markdown(table, drops, args, left_out)
    write_table(text, table, args.out)
    write_rows(rows, args.out + "_runs.csv")
    print(text)
    print(f"wrote {args.out}.md, {args.out}.csv and {args.out}_runs.csv")


if __name__ == "__main__":
    main()
