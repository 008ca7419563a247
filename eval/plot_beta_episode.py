"""Communication over one episode, like the paper's Figure 3a: g_t / R at each timestep t of
greedy test episodes of trained models (g_t: ordered pairs that exchanged a message at step t;
R = N(N-1)), counted by the communication counter exactly as beta is.

    python eval/plot_beta_episode.py --models results/grid/runs/3s_vs_4z__vbc_vdn__1__*/model.pt \
        --out figures/beta_episode

One line per model (labelled by its method and seed): the mean over the episodes still running
at step t, with a 95% Student-t band over those episodes. Writes ``<out>.png``, ``<out>.svg``
and ``<out>.csv`` (model, method, seed, step, mean, low, high, episodes).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Literal

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
import vbc  # noqa: E402
from eval.runs import label, load_learner, mean_ci, save_figure, write_rows  # noqa: E402
from wrappers.comm_counter import CommCounter  # noqa: E402


@dataclass
class BetaEpisodeArgs:
    """Plot g_t / R over the timesteps of test episodes of trained models."""

    models: tuple[str, ...]
    """model.pt or checkpoint.pt files written by vbc.py"""
    out: str = "figures/beta_episode"
    """output path without extension (.png, .svg and .csv are written)"""
    episodes: int = 64
    """test episodes per model"""
    seed: int = 12345
    """seed of the test battles"""
    min_episodes: int = 5
    """draw a step only while at least this many episodes are still running (the tail is noisy)"""
    thresholds: Literal["own", "calibrated"] = "own"
    """VBC at its run's own thresholds or at those eval/calibrate.py's paper rule chose (calibration.json)"""


def communication_by_step(path: str, episodes: int, seed: int, thresholds: str = "own") -> tuple[np.ndarray, vbc.Args]:
    """g_t / R for each test episode (rows) and step (columns; NaN after the episode ended)."""
    learner, run_args = load_learner(path, thresholds)
    kwargs = vbc.parse_env_kwargs(run_args.env_kwargs)
    env = CommCounter(vbc.make_env(run_args.env, episodes, seed, kwargs), seed=seed)
    pairs_possible = env.n_agents * (env.n_agents - 1)
    per_step: list[np.ndarray] = []

    def record(info: dict, active: np.ndarray) -> None:
        g = info["comm_pairs"] / pairs_possible  # g_t of each battle
        per_step.append(np.where(active, g, np.nan))

    vbc.evaluate(learner, env, episodes, seed=seed, on_step=record)
    return np.stack(per_step, axis=1), run_args


def curves(args: BetaEpisodeArgs) -> list[dict]:
    if args.episodes < 2:
        raise ValueError(f"--episodes must be >= 2 (the band needs two), got {args.episodes}")
    rows = []
    for path in args.models:
        fractions, run_args = communication_by_step(path, args.episodes, args.seed, args.thresholds)
        for t in range(fractions.shape[1]):
            running = fractions[:, t][~np.isnan(fractions[:, t])]
            if len(running) < args.min_episodes:
                break
            mean, low, high = mean_ci(running[:, None])
            rows.append({"model": path, "env": envs.canonical_name(run_args.env), "method": run_args.exp_name,
                         "seed": run_args.seed, "step": t + 1, "mean": float(mean[0]), "low": float(low[0]),
                         "high": float(high[0]), "episodes": len(running)})
    return rows


def plot(rows: list[dict], out: str) -> None:
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for k, model in enumerate(dict.fromkeys(r["model"] for r in rows)):
        part = [r for r in rows if r["model"] == model]
        steps = [r["step"] for r in part]
        ax.plot(steps, [r["mean"] for r in part], color=f"C{k}",
                label=f"{label(part[0]['method'])} seed {part[0]['seed']} ({part[0]['env']})")
        ax.fill_between(steps, [r["low"] for r in part], [r["high"] for r in part], color=f"C{k}", alpha=0.2,
                        linewidth=0)
    ax.set_xlabel("timestep of the episode")
    ax.set_ylabel("g_t / R (pairs talking / all pairs)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("communication over an episode: mean over running test episodes, 95% t-interval", fontsize=9)
    save_figure(fig, out)


def main() -> None:
    args = tyro.cli(BetaEpisodeArgs)
    try:
        rows = curves(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    if not rows:
        raise SystemExit(f"error: fewer than --min-episodes {args.min_episodes} episodes to draw")
    plot(rows, args.out)
    write_rows(rows, args.out + ".csv")
    print(f"wrote {args.out}.png, {args.out}.svg and {args.out}.csv")


if __name__ == "__main__":
    main()
