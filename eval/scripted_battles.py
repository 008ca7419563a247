"""How a scripted team fares on each combat scenario: a reference point for learned win rates.

    python eval/scripted_battles.py                          # the paper's six maps and 3m
    python eval/scripted_battles.py --envs 3s5z --episodes 512 --out figures/scripted_battles
    python eval/scripted_battles.py --team stop --no-auto-acquire   # standing still under SMAClite's idle rule

The team plays ``envs.combat.scripted.attack_nearest`` (each unit attacks the nearest enemy in
range, healers first, else walks towards the enemy; medivacs heal the most hurt ally), i.e.
about what the built-in AI does to it. Prints, per scenario, the win rate (with its binomial
standard error), mean return, enemies killed, allies lost and episode length over
``--episodes`` battles; ``--out`` also writes them as ``<out>.md`` and ``<out>.csv``.
``--team stop`` has every agent stop every step instead: it wins only because idle agents fight
back (the simulator's default, StarCraft II's rule; ``--no-auto-acquire`` for SMAClite's, where
it wins nothing).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Literal

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from envs.combat import PAPER_SCENARIOS, core  # noqa: E402
from envs.combat.scripted import attack_nearest  # noqa: E402
from eval.runs import write_table  # noqa: E402


@dataclass
class ScriptedArgs:
    """Play the scripted attack-nearest team on combat scenarios."""

    envs: tuple[str, ...] = (*PAPER_SCENARIOS, "3m")
    """combat scenarios to play"""
    team: Literal["attack_nearest", "stop"] = "attack_nearest"
    """the scripted team: attack the nearest enemy (envs.combat.scripted), or stop every step"""
    auto_acquire: bool = True
    """idle agents attack what comes near (StarCraft II's rule, the default); off: they stand (SMAClite's)"""
    terrain: bool = True
    """play on the scenarios' terrain (SMAClite's pathable cells of the SMAC maps, the default); off: open maps"""
    episodes: int = 256
    """battles per scenario (played at once, one batch)"""
    seed: int = 12345
    """seed of the battles' start positions"""
    out: str | None = None
    """write <out>.md and <out>.csv as well"""


def play(scenario: str, episodes: int, seed: int, team: str = "attack_nearest",
         auto_acquire: bool = True, terrain: bool = True) -> dict[str, float]:
    """The first battle of each of ``episodes`` parallel battles, played by the scripted team."""
    env = envs.make(scenario, num_envs=episodes, seed=seed, auto_acquire=auto_acquire, terrain=terrain)
    _, _, avail = env.reset(seed=seed)
    active = np.ones(episodes, dtype=bool)
    won = np.zeros(episodes, dtype=bool)
    returns, killed, lost, length = (np.zeros(episodes) for _ in range(4))
    while active.any():
        actions = attack_nearest(env, avail) if team == "attack_nearest" else np.where(
            avail[..., core.STOP], core.STOP, core.NO_OP)
        _, _, avail, reward, done, info = env.step(actions)
        returns += np.where(active, reward, 0.0)
        finished = active & done
        won |= finished & info["won"]
        for values, key in ((killed, "dead_enemies"), (lost, "dead_allies"), (length, "episode_length")):
            values[finished] = info[key][finished]
        active &= ~done
    win_rate = won.mean()
    return {"scenario": scenario, "win_rate": float(win_rate),
            "win_rate_se": float(np.sqrt(win_rate * (1 - win_rate) / episodes)),
            "return": float(returns.mean()), "enemies_killed": float(killed.mean()), "enemies": env.n_enemies,
            "allies_lost": float(lost.mean()), "allies": env.n_agents, "episode_length": float(length.mean())}


def markdown(rows: list[dict], episodes: int, team: str = "attack_nearest", auto_acquire: bool = True,
             terrain: bool = True) -> str:
    who = "Scripted attack-nearest team" if team == "attack_nearest" else "A team that only stops"
    flags = ((" --team stop" if team == "stop" else "") + ("" if auto_acquire else " --no-auto-acquire")
             + ("" if terrain else " --no-terrain"))
    rule = (", idle agents fighting what comes near (StarCraft II's rule)" if auto_acquire
            else ", idle agents standing (SMAClite's rule)")
    rule += ", on the maps' terrain" if terrain else ", on open maps"
    lines = [f"{who}{rule}, {episodes} battles per scenario (`eval/scripted_battles.py{flags}`).", "",
             "| scenario | win rate | return | enemies killed | allies lost | episode length |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['win_rate']:.1%} ± {r['win_rate_se']:.1%} | {r['return']:.1f} | "
                     f"{r['enemies_killed']:.1f} of {r['enemies']} | {r['allies_lost']:.1f} of {r['allies']} | "
                     f"{r['episode_length']:.0f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    args = tyro.cli(ScriptedArgs)
    if args.episodes < 1:
        raise SystemExit(f"error: --episodes must be >= 1, got {args.episodes}")
    combat = envs.combat_names()
    unknown = [e for e in args.envs if e not in combat]
    if unknown:
        raise SystemExit(f"error: not combat scenarios: {', '.join(unknown)}; choose from {', '.join(combat)}")
    rows = [play(envs.canonical_name(e), args.episodes, args.seed, args.team, args.auto_acquire, args.terrain)
            for e in args.envs]
    text = markdown(rows, args.episodes, args.team, args.auto_acquire, args.terrain)
    print(text, end="")
    if args.out:
        write_table(text, rows, args.out)


if __name__ == "__main__":
    main()
