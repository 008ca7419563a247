"""Predator-prey matches between saved models (or the heuristics), as in the paper's figure.

    python eval/predator_prey_match.py --predators runs/pp_vbc/checkpoint.pt --prey runs/pp_qmix_prey/checkpoint.pt
    python eval/predator_prey_match.py --predators runs/pp_vbc/checkpoint.pt            # against heuristic prey

Each side is "heuristic" or a vbc.py checkpoint trained for that side (predators with the
default ``--env predator_prey``, prey with ``--env-kwargs '{"team": "prey"}'``); models play
greedily and communicate as their method does at execution.

Predators' normalized score: the mean number of catches per episode (touching predator-prey
pairs, summed over the episode's steps; each is worth +10 to the predators in mpe2) in this
match, divided by that of heuristic predators against heuristic prey on the same episodes
(same seeds). Above 1, the predators do better than the heuristic reference would. Also
printed: each model side's beta (communication overhead, as the communication counter
defines it).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import vbc  # noqa: E402
from envs.predator_prey import TeamView, catches, heuristic_actions  # noqa: E402
from wrappers.comm_counter import beta  # noqa: E402


@dataclass
class MatchArgs:
    """Pit predators against prey and report the predators' normalized score and beta."""

    predators: str = "heuristic"
    """"heuristic" or a checkpoint trained for the predators"""
    prey: str = "heuristic"
    """"heuristic" or a checkpoint trained for the prey"""
    episodes: int = 100
    """episodes per match"""
    seed: int = 0
    """seed of the first episode (episode k uses seed + k)"""


def play(predators: str, prey: str, episodes: int, seed: int) -> dict[str, float]:
    """Mean catches per episode and the models' beta for one pairing."""
    view = TeamView(team="predators", opponent=prey if prey == "heuristic" else vbc.opponent_factory(prey))
    policy = None
    if predators != "heuristic":
        obs_dim = max(int(np.prod(view.observation_space(a).shape)) for a in view.possible_agents)
        policy = vbc.GreedyPolicy(predators, num_envs=1, n_agents=len(view.possible_agents), obs_dim=obs_dim,
                                  n_actions=5)
    sizes = np.array([a.size for a in view.inner.unwrapped.world.agents])
    total_catches, betas = [], {"predators": [], "prey": []}
    for k in range(episodes):
        observations, _ = view.reset(seed=seed + k)
        if policy is not None:
            policy.reset(np.ones(1, dtype=bool))
        caught, g_pred, g_prey = 0, [], []
        while view.agents:
            if policy is None:
                chosen = heuristic_actions(view.positions(), view._is_predator)
                actions = {a: int(chosen[view.all_agents.index(a)]) for a in view.agents}
            else:
                obs = np.stack([np.asarray(observations[a], dtype=np.float32) for a in view.possible_agents])[None]
                chosen = policy.act(obs, np.ones((1, len(view.possible_agents), 5), dtype=bool))[0]
                actions = dict(zip(view.possible_agents, (int(c) for c in chosen), strict=True))
                g_pred.append(int(policy.last_replies.sum()))
            observations, _, _, _, _ = view.step(actions)
            if view.opponent_policy is not None:
                g_prey.append(int(view.opponent_policy.last_replies.sum()))
            caught += catches(view.positions(), sizes, view._is_predator)
        total_catches.append(caught)
        if g_pred:
            betas["predators"].append(beta(np.array(g_pred), len(view.possible_agents)))
        if g_prey:
            betas["prey"].append(beta(np.array(g_prey), len(view.opponents)))
    return {"catches": float(np.mean(total_catches)),
            **{f"beta_{side}": float(np.mean(v)) for side, v in betas.items() if v}}


def match(args: MatchArgs) -> dict[str, float]:
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    result = play(args.predators, args.prey, args.episodes, args.seed)
    reference = play("heuristic", "heuristic", args.episodes, args.seed)
    result["reference_catches"] = reference["catches"]
    result["normalized_score"] = result["catches"] / max(reference["catches"], 1e-9)
    return result


def main() -> None:
    args = tyro.cli(MatchArgs)
    try:
        result = match(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    line = (f"predators {args.predators} vs prey {args.prey}: {result['catches']:.2f} catches per episode "
            f"(heuristic reference {result['reference_catches']:.2f}), normalized score "
            f"{result['normalized_score']:.3f}")
    for side in ("predators", "prey"):
        if f"beta_{side}" in result:
            line += f", {side}' beta {result[f'beta_{side}']:.4f}"
    print(line)


if __name__ == "__main__":
    main()
