"""Variance Based Control (Zhang, Zhang & Lin, NeurIPS 2019), in one file.

Status: the environments come first. This file so far sets up the batched environment and
measures a uniformly random policy on it (win rate, return, episode length), which is the
floor every learner must beat. The VBC learner itself (agent network, message encoder,
mixers, variance penalty, Algorithm 1) is the next piece of work and will live here.

    python vbc.py --env 3s_vs_4z
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import tyro

import envs


@dataclass
class Args:
    env: str = "3s_vs_4z"
    """scenario to run (see envs.names())"""
    seed: int = 1
    """seed of the environments and of the policy"""
    num_envs: int = 8
    """battles run side by side"""
    eval_episodes: int = 100
    """episodes to measure"""


def main(args: Args) -> None:
    env = envs.make(args.env, num_envs=args.num_envs, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    _, _, avail = env.reset(seed=args.seed)
    returns, wins, lengths = [], [], []
    episode_return = np.zeros(env.num_envs)
    start = time.perf_counter()
    while len(returns) < args.eval_episodes:
        actions = np.argmax(rng.random(avail.shape) * avail, axis=-1)  # uniform over available actions
        _, _, avail, reward, done, info = env.step(actions)
        episode_return += reward
        for e in np.flatnonzero(done):
            returns.append(episode_return[e])
            wins.append(info["won"][e])
            lengths.append(info["episode_length"][e])
        episode_return[done] = 0.0
    n = args.eval_episodes
    print(f"{args.env}: random policy over {n} episodes: win rate {np.mean(wins[:n]):.1%}, "
          f"return {np.mean(returns[:n]):.2f} (max 20), length {np.mean(lengths[:n]):.1f} steps, "
          f"{sum(lengths) / (time.perf_counter() - start):,.0f} env-steps/s")


if __name__ == "__main__":
    try:
        main(tyro.cli(Args))
    except ValueError as error:  # bad input: one clear line, no traceback
        raise SystemExit(f"error: {error}") from None
