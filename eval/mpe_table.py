"""The particle-world results, like the paper's Figure 4: cooperative navigation (average
distance to the landmarks, collisions, beta) and predator-prey (the predators' normalized score
against the heuristic prey, beta) for every method found in the run folders.

    python eval/mpe_table.py --runs results/grid/runs --out figures/mpe_table

Each run contributes its final test (test.json) or, without one, the mean of its last ``--last``
evaluations (columns of its metrics.csv); ``--thresholds calibrated`` takes VBC's final test at the
thresholds eval/calibrate.py's paper rule chose for it (its calibration.json), as the paper tuned them;
a cell is the mean over seeds +- the 95% Student-t half-width. Predator-prey's normalized score
is the catches per episode divided by those of the heuristic predators against the same
heuristic prey (eval/predator_prey_match.py, ``--reference-episodes`` episodes): above 1, the
learned predators beat the hand-written ones. The paper's navigation figures are given beside
ours; its distances are on another scale (the paper does not say how it averages them: ours is
envs/navigation.py's mean over landmarks and steps), so compare the ordering, not the values.
Each table ends with random play (uniform random actions) on the runs' test battles: the floor a
learned team has to beat. Navigation also has agents parked one on each landmark from the first
step (distance 0): where two landmarks lie closer than two agents' radii their agents touch, so
perfect cover itself collides, more than random play does. Writes ``<out>.md`` and ``<out>.csv``.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Literal

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import vbc  # noqa: E402
from eval.runs import find_runs, label, summarize, with_thresholds, write_table  # noqa: E402

# The paper's cooperative navigation figures (6 agents): average distance, collisions.
PAPER_NAVIGATION = {"vbc_vdn": (2.687, 0.169), "schednet": (2.798, 0.176), "fc": (2.990, 0.161),
                    "vdn": (3.886, 1.872)}


@dataclass
class MpeTableArgs:
    """Tabulate cooperative navigation and predator-prey results, methods as rows."""

    runs: tuple[str, ...] = ("runs",)
    """folders holding run folders"""
    out: str = "figures/mpe_table"
    """output path without extension (.md and .csv are written)"""
    last: int = 5
    """evaluations at the end of each run that are averaged"""
    reference_episodes: int = 100
    """episodes of heuristic predators against heuristic prey for the normalized score"""
    random_episodes: int = 256
    """test battles played by random play (the final test's, vbc.TEST_SEED); 0 leaves the row out"""
    thresholds: Literal["own", "calibrated"] = "own"
    """VBC's final test at its own thresholds (args.json) or at those eval/calibrate.py's paper rule chose
    (calibrated: from each run's calibration.json)"""


def heuristic_catches(episodes: int) -> float:
    from eval.predator_prey_match import play

    return play("heuristic", "heuristic", episodes, seed=0)["catches"]


def random_play(env_name: str, episodes: int, seed: int = vbc.TEST_SEED) -> dict[str, float]:
    """Mean return and the env's own episode metrics of uniform random actions, one episode of each
    of ``episodes`` battles seeded as the final test seeds them, with the standard error of each."""
    battles = vbc.make_env(env_name, episodes, seed, {})
    rng = np.random.default_rng(seed)
    _, _, avail = battles.reset(seed=seed)
    active, returns, metrics = np.ones(episodes, dtype=bool), np.zeros(episodes), {}
    while active.any():
        _, _, avail, reward, done, info = battles.step((rng.random(avail.shape) * avail).argmax(-1))
        returns += np.where(active, reward, 0.0)
        finished = active & done
        for key, values in info.items():
            if key.startswith("episode_") and key != "episode_length":
                metrics.setdefault(key[len("episode_"):], np.zeros(episodes))[finished] = values[finished]
        active &= ~done
    return vbc.mean_and_se({"return": returns, **metrics})


def random_row(env_name: str, episodes: int, metrics: tuple[str, ...]) -> dict:
    """random_play as a table row: the mean +- 1.96 standard errors over its battles."""
    played = random_play(env_name, episodes)
    row = {"env": env_name, "method": "random", "seeds": 0, "env_steps": 0,
           "source": f"random play on the {episodes} test battles"}
    for metric in metrics:
        row[metric] = played.get(metric, 0.0)
        row[f"{metric}_ci"] = 1.96 * played.get(f"{metric}_se", 0.0)
    return row


def parked_row(episodes: int, seed: int = vbc.TEST_SEED) -> dict:
    """Navigation's collisions of agents parked one on each landmark for the whole episode, on the
    test battles: the price of perfect cover (distance 0)."""
    from envs.navigation import collisions

    battles = vbc.make_env("navigation", episodes, seed, {})
    battles.reset(seed=seed)
    steps = battles.episode_limit
    per_battle = []
    for game in battles.envs:
        world = game.unwrapped.world
        landmarks = np.array([lm.state.p_pos for lm in world.landmarks])
        per_battle.append(steps * collisions(landmarks, np.array([a.size for a in world.agents])))
    cover = vbc.mean_and_se({"collisions": np.array(per_battle)})
    nan = float("nan")
    return {"env": "navigation", "method": "parked", "seeds": 0, "env_steps": 0,
            "source": f"agents parked on the landmarks of the {episodes} test battles",
            "distance": 0.0, "distance_ci": 0.0, "collisions": cover["collisions"],
            "collisions_ci": 1.96 * cover["collisions_se"],
            "beta": 0.0, "beta_ci": 0.0, "return": nan, "return_ci": 0.0}


def table(args: MpeTableArgs, reference_catches: float | None = None) -> list[dict]:
    """Rows for navigation and predator_prey runs; ``reference_catches`` is computed if not given."""
    runs = with_thresholds(find_runs(args.runs), args.thresholds)
    navigation = summarize([r for r in runs if r.env == "navigation"], ("distance", "collisions", "beta", "return"),
                           args.last)
    if navigation and args.random_episodes > 0:
        navigation.append(random_row("navigation", args.random_episodes, ("distance", "collisions", "beta", "return")))
        navigation.append(parked_row(args.random_episodes))
    for row in navigation:
        row["paper_distance"], row["paper_collisions"] = PAPER_NAVIGATION.get(row["method"], (float("nan"),) * 2)
    predators = [r for r in runs if r.env == "predator_prey"]
    prey_rows = summarize(predators, ("catches", "beta"), args.last)
    if prey_rows and args.random_episodes > 0:
        prey_rows.append(random_row("predator_prey", args.random_episodes, ("catches", "beta")))
    if prey_rows:
        reference = reference_catches if reference_catches is not None else heuristic_catches(args.reference_episodes)
        for row in prey_rows:
            row["reference_catches"] = reference
            row["normalized_score"] = row["catches"] / reference
            row["normalized_score_ci"] = row["catches_ci"] / reference
    if not navigation and not prey_rows:
        raise ValueError(f"no navigation or predator_prey runs found in {', '.join(args.runs)}")
    return navigation + prey_rows


def pm(row: dict, metric: str, fmt: str) -> str:
    if row[metric] != row[metric]:
        return "-"
    half = row[f"{metric}_ci"]
    return format(row[metric], fmt) + (f" ± {format(half, fmt)}" if half > 0 else "")


def name_seeds_steps(row: dict) -> str:
    """The first three cells of a row; random play has no seeds and no training."""
    if row["method"] in ("random", "parked"):
        return f"| {'random play' if row['method'] == 'random' else 'parked on the landmarks'} | - | - |"
    return f"| {label(row['method'])} | {row['seeds']} | {row['env_steps']:,} |"


def markdown(rows: list[dict]) -> str:
    lines = []
    navigation = [r for r in rows if r["env"] == "navigation"]
    if navigation:
        sources = "; ".join(dict.fromkeys(r["source"] for r in navigation))
        lines += [f"**Cooperative navigation** (mean over seeds ± 95% t-interval; each run: {sources}; the paper's "
                  "values in brackets)", "",
                  "| method | seeds | steps | avg distance | collisions | beta | return |", "|---" * 7 + "|"]
        for r in navigation:
            paper_d = "" if r["paper_distance"] != r["paper_distance"] else f" ({r['paper_distance']:.3f})"
            paper_c = "" if r["paper_collisions"] != r["paper_collisions"] else f" ({r['paper_collisions']:.3f})"
            lines.append(f"{name_seeds_steps(r)} {pm(r, 'distance', '.3f')}"
                         f"{paper_d} | {pm(r, 'collisions', '.3f')}{paper_c} | {pm(r, 'beta', '.1%')} | "
                         f"{pm(r, 'return', '.2f')} |")
        lines.append("")
    predators = [r for r in rows if r["env"] == "predator_prey"]
    if predators:
        lines += [f"**Predator-prey**: learned predators against heuristic prey; normalized score = catches / "
                  f"heuristic predators' catches ({predators[0]['reference_catches']:.2f} per episode); each run: "
                  f"{'; '.join(dict.fromkeys(r['source'] for r in predators))}", "",
                  "| method | seeds | steps | catches per episode | normalized score | beta |", "|---" * 6 + "|"]
        for r in predators:
            lines.append(f"{name_seeds_steps(r)} {pm(r, 'catches', '.2f')} | "
                         f"{pm(r, 'normalized_score', '.3f')} | {pm(r, 'beta', '.1%')} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    args = tyro.cli(MpeTableArgs)
    try:
        rows = table(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    text = markdown(rows)
    write_table(text, rows, args.out)
    print(text)


if __name__ == "__main__":
    main()
