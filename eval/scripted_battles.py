"""How a scripted team fares on each combat scenario: a reference point for learned win rates.

    python eval/scripted_battles.py                          # the paper's six maps and 3m
    python eval/scripted_battles.py --envs 3s5z --episodes 512 --out figures/scripted_battles
    python eval/scripted_battles.py --team stop --no-auto-acquire   # standing still under SMAClite's idle rule
    python eval/scripted_battles.py --clocks sc2 smaclite           # under StarCraft II's clock and SMAClite's
    python eval/scripted_battles.py --unit-figures smac ladder      # with SMAC's units and the ladder's

The team plays ``envs.combat.scripted.attack_nearest`` (each unit attacks the nearest enemy in
range, healers first, else walks towards the enemy; medivacs heal the most hurt ally), i.e.
about what the built-in AI does to it. Prints, per scenario, the win rate (with its binomial
standard error), mean return, enemies killed, allies lost and episode length over
``--episodes`` battles; ``--out`` also writes them as ``<out>.md`` and ``<out>.csv``.
``--team stop`` has every agent stop every step instead: it wins only because idle agents fight
back (the simulator's default, StarCraft II's rule; ``--no-auto-acquire`` for SMAClite's, where
it wins nothing). ``--clocks`` plays each scenario under each clock named (``envs.combat.clock``:
StarCraft II's by default; SMAClite's, under which runs made before the clock existed trained).
``--unit-figures`` plays each scenario whose units differ between the sets of unit figures
(``envs.unit_figures_names()``: the battles of stalkers, marauders, medivacs and hydralisks)
under each set named, "liberty" (SMAC's with the game's scan range) by default, "smac" (SMAClite's
scan range) and/or "ladder" (``envs.combat.units.FIGURE_CHANGES``); the others play once ("any").
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from envs.combat import PAPER_SCENARIOS, core  # noqa: E402
from envs.combat.scenarios import LAYOUTS  # noqa: E402
from envs.combat.scripted import attack_nearest  # noqa: E402
from envs.combat.units import DEFAULT_UNIT_FIGURES, UNIT_FIGURES  # noqa: E402
from eval.runs import write_table  # noqa: E402

ClockName = Literal["sc2", "smaclite"]
FigureSet = Literal["liberty", "smac", "ladder"]
LayoutName = Literal["smac", "open"]
# tyro's choices are envs.combat's own sets.
assert get_args(FigureSet) == UNIT_FIGURES and get_args(LayoutName) == LAYOUTS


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
    """play on the scenarios' terrain (the pathable cells of the SMAC maps, the default); off: open maps"""
    layout: LayoutName = "smac"
    """6h_vs_8z's layout: SMAC's walled arena (the default), or the open map the simulator had first"""
    clocks: tuple[ClockName, ...] = ("sc2",)
    """the clocks to play each scenario under: StarCraft II's (the default) and/or SMAClite's"""
    unit_figures: tuple[FigureSet, ...] = (DEFAULT_UNIT_FIGURES,)
    """the sets of unit figures to play the scenarios they matter to under: SMAC's (the default) and/or
    the ladder's"""
    episodes: int = 256
    """battles per scenario (played at once, one batch)"""
    seed: int = 12345
    """seed of the battles' start positions"""
    out: str | None = None
    """write <out>.md and <out>.csv as well"""


def play(scenario: str, episodes: int, seed: int, team: str = "attack_nearest",
         auto_acquire: bool = True, terrain: bool = True, clock: str = "sc2",
         unit_figures: str = DEFAULT_UNIT_FIGURES, layout: str = "smac") -> dict[str, float | str]:
    """The first battle of each of ``episodes`` parallel battles, played by the scripted team."""
    env = envs.make(scenario, num_envs=episodes, seed=seed, auto_acquire=auto_acquire, terrain=terrain, clock=clock,
                    unit_figures=unit_figures, layout=layout)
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
    figures = unit_figures if envs.canonical_name(scenario) in envs.unit_figures_names() else "any"
    return {"scenario": scenario, "clock": clock, "unit_figures": figures, "win_rate": float(win_rate),
            "win_rate_se": float(np.sqrt(win_rate * (1 - win_rate) / episodes)),
            "return": float(returns.mean()), "enemies_killed": float(killed.mean()), "enemies": env.n_enemies,
            "allies_lost": float(lost.mean()), "allies": env.n_agents, "episode_length": float(length.mean())}


def markdown(rows: list[dict], episodes: int, team: str = "attack_nearest", auto_acquire: bool = True,
             terrain: bool = True, layout: str = "smac") -> str:
    who = "Scripted attack-nearest team" if team == "attack_nearest" else "A team that only stops"
    clocks = list(dict.fromkeys(r["clock"] for r in rows))
    sets = list(dict.fromkeys(r["unit_figures"] for r in rows if r["unit_figures"] != "any"))
    flags = ((" --team stop" if team == "stop" else "") + ("" if auto_acquire else " --no-auto-acquire")
             + ("" if terrain else " --no-terrain") + ("" if clocks == ["sc2"] else f" --clocks {' '.join(clocks)}")
             + ("" if sets in ([], [DEFAULT_UNIT_FIGURES]) else f" --unit-figures {' '.join(sets)}")
             + ("" if layout == "smac" else f" --layout {layout}"))
    rule = (", idle agents fighting what comes near (StarCraft II's rule)" if auto_acquire
            else ", idle agents standing (SMAClite's rule)")
    rule += ", on the maps' terrain" if terrain else ", on open maps"
    rule += "" if layout == "smac" else ", 6h_vs_8z on the open map the simulator had first"
    lines = [f"{who}{rule}, {episodes} battles a row (`eval/scripted_battles.py{flags}`). "
             "Clock sc2: StarCraft II's, an agent step is 0.357 s of the Faster-speed unit figures; smaclite: "
             "SMAClite's, 0.5 s (envs/combat/README.md, Clock). Unit figures: smac, those of SMAC's maps; "
             "ladder, the ladder's, which the simulator had first; any where the battle's units are the "
             "same in both (envs/combat/README.md, Unit figures).", "",
             "| scenario | clock | unit figures | win rate | return | enemies killed | allies lost | episode length |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['clock']} | {r['unit_figures']} | "
                     f"{r['win_rate']:.1%} ± {r['win_rate_se']:.1%} | "
                     f"{r['return']:.1f} | "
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
    if not args.clocks:
        raise SystemExit(f"error: --clocks takes one or more of {', '.join(get_args(ClockName))}")
    if not args.unit_figures:
        raise SystemExit(f"error: --unit-figures takes one or more of {', '.join(get_args(FigureSet))}")
    depends = envs.unit_figures_names()
    rows = [play(name, args.episodes, args.seed, args.team, args.auto_acquire, args.terrain, clock, figures,
                 args.layout)
            for name in map(envs.canonical_name, args.envs) for clock in args.clocks
            for figures in (args.unit_figures if name in depends else (DEFAULT_UNIT_FIGURES,))]
    text = markdown(rows, args.episodes, args.team, args.auto_acquire, args.terrain, args.layout)
    print(text, end="")
    if args.out:
        write_table(text, rows, args.out)


if __name__ == "__main__":
    main()
