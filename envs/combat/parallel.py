"""A PettingZoo ParallelEnv view of one battle.

It runs the same kernels as ``CombatEnv`` (a batch of one), so for the same seed and actions
both give the same trajectory.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from envs.combat import core
from envs.combat.env import CombatEnv


class CombatParallelEnv(ParallelEnv):
    """One SMAC-like battle for PettingZoo users.

    Agents are ``agent_0 .. agent_{N-1}`` in SMAC's unit order. Each observation is a dict
    ``{"observation": float32 [obs_dim], "action_mask": int8 [n_actions]}`` (the mask is
    also in ``infos[agent]["action_mask"]``); ``state()`` is SMAC's global state. Every living
    agent receives the team reward. An agent that dies is terminated and leaves ``agents``;
    when the battle ends all remaining agents are terminated (a result) or truncated (the
    episode limit). Keyword arguments are those of ``CombatEnv`` (``invalid_action="stop"``
    turns unavailable actions into stop instead of raising).
    """

    metadata = {"name": "combat_v0", "render_modes": ["rgb_array"], "is_parallelizable": True,
                "render_fps": CombatEnv.metadata["render_fps"]}

    def __init__(self, scenario: str = "3s_vs_4z", render_mode: str | None = None, **kwargs: Any) -> None:
        # No auto-reset: the view keeps a finished battle's last frame until reset().
        self._battle = CombatEnv(scenario, num_envs=1, render_mode=render_mode, autoreset=False, **kwargs)
        self.render_mode = render_mode
        self.scenario = self._battle.scenario
        self.possible_agents = [f"agent_{i}" for i in range(self._battle.n_agents)]
        self.agents: list[str] = []
        self.state_space = spaces.Box(-1.0, 1.0, (self._battle.state_dim,), dtype=np.float32)
        self._state = np.zeros(self._battle.state_dim, dtype=np.float32)
        # One space object per agent, made once: PettingZoo expects the same object every call.
        b = self._battle
        self._observation_spaces = {a: spaces.Dict({
            "observation": spaces.Box(-1.0, 1.0, (b.obs_dim,), dtype=np.float32),
            "action_mask": spaces.Box(0, 1, (b.n_actions,), dtype=np.int8),
        }) for a in self.possible_agents}
        self._action_spaces = {a: spaces.Discrete(b.n_actions) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        obs, state, avail = self._battle.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._state = state[0]
        return self._per_agent(obs[0], avail[0])

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for agents that are not acting: {sorted(unknown)}; acting: {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for acting agents {missing}; every agent in env.agents needs one")
        joint = np.full((1, self._battle.n_agents), core.NO_OP, dtype=np.int64)  # dead agents no-op
        for name, action in actions.items():
            joint[0, self.possible_agents.index(name)] = int(action)
        try:
            obs, state, avail, reward, done, info = self._battle.step(joint)
        except ValueError as error:  # name the agent as PettingZoo users know it
            raise ValueError(re.sub(r"^env 0, agent (\d+):", r"agent_\1:", str(error))) from None
        obs, avail, self._state = obs[0], avail[0], state[0]
        alive = ~avail[:, core.NO_OP]  # dead agents can only no-op
        observations, infos = self._per_agent(obs, avail)
        battle_over = bool(done[0])
        truncated = bool(info["truncated"][0])
        rewards = {a: float(reward[0]) for a in self.agents}
        terminations = {a: (battle_over and not truncated) or not alive[i] for i, a in self._indexed(self.agents)}
        truncations = {a: truncated and bool(alive[i]) for i, a in self._indexed(self.agents)}
        for a in self.agents:
            infos[a]["won"] = bool(info["won"][0])
        self.agents = [] if battle_over else [a for i, a in self._indexed(self.agents) if alive[i]]
        return observations, rewards, terminations, truncations, infos

    def _indexed(self, agents: list[str]) -> list[tuple[int, str]]:
        return [(self.possible_agents.index(a), a) for a in agents]

    def _per_agent(self, obs: np.ndarray, avail: np.ndarray) -> tuple[dict, dict]:
        observations, infos = {}, {}
        for i, a in self._indexed(self.agents):
            mask = avail[i].astype(np.int8)
            observations[a] = {"observation": obs[i].copy(), "action_mask": mask}
            infos[a] = {"action_mask": mask.copy()}
        return observations, infos

    def state(self) -> np.ndarray:
        return self._state.copy()

    def render(self) -> np.ndarray | None:
        """The battle as an RGB array (``render_mode="rgb_array"``), else None."""
        return self._battle.render(0)

    def close(self) -> None:
        self._battle.close()


def parallel_env(scenario: str = "3s_vs_4z", **kwargs: Any) -> CombatParallelEnv:
    """A PettingZoo ParallelEnv of one battle of ``scenario``; see ``CombatParallelEnv``."""
    return CombatParallelEnv(scenario, **kwargs)
