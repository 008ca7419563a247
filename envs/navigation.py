"""Cooperative navigation: mpe2's simple_spread, N agents (6 by default) covering N landmarks.

A batched env through the PettingZoo adapter, with the two figures of the paper's table in
``info``, per step and, where an episode ended, per episode:

- ``distance``: the mean over landmarks of the distance from the landmark to the nearest
  agent (the one covering it); ``episode_distance`` is its mean over the episode's steps;
- ``collisions``: the number of pairs of agents touching (centres closer than the sum of
  their sizes); ``episode_collisions`` is its sum over the episode.

Actions are mpe2's discrete ones (0 no-op, 1-4 push left/right/down/up); episodes end by
truncation after ``max_cycles`` steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.pettingzoo_adapter import PettingZooBatchEnv


def coverage_distance(agent_pos: np.ndarray, landmark_pos: np.ndarray) -> float:
    """Mean over landmarks of the distance to the nearest agent: [N, 2], [L, 2] -> float."""
    d = np.linalg.norm(landmark_pos[:, None] - agent_pos[None], axis=-1)
    return float(d.min(1).mean())


def collisions(agent_pos: np.ndarray, sizes: np.ndarray) -> int:
    """Pairs of agents whose centres are closer than the sum of their sizes."""
    d = np.linalg.norm(agent_pos[:, None] - agent_pos[None], axis=-1)
    touching = d < sizes[:, None] + sizes[None]
    return int(np.triu(touching, k=1).sum())


class NavigationEnv(PettingZooBatchEnv):
    """``num_envs`` simple_spread games of ``n_agents`` agents (see the module docstring)."""

    def __init__(self, num_envs: int = 1, seed: int | None = None, n_agents: int = 6, max_cycles: int = 25,
                 local_ratio: float = 0.5) -> None:
        from mpe2 import simple_spread_v3

        def make() -> Any:
            return simple_spread_v3.parallel_env(N=n_agents, local_ratio=local_ratio, max_cycles=max_cycles,
                                                 continuous_actions=False)

        super().__init__(make, num_envs=num_envs, seed=seed, team_reward="mean", episode_limit=max_cycles)

    def step_metrics(self, env: Any) -> dict[str, tuple[float, str]]:
        world = env.unwrapped.world
        pos = np.array([a.state.p_pos for a in world.agents])
        landmarks = np.array([lm.state.p_pos for lm in world.landmarks])
        sizes = np.array([a.size for a in world.agents])
        return {"distance": (coverage_distance(pos, landmarks), "mean"),
                "collisions": (float(collisions(pos, sizes)), "sum")}
