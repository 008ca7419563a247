"""Any PettingZoo ParallelEnv with discrete actions, as a batched env for vbc.py.

``PettingZooBatchEnv(make_env, num_envs=K, seed=...)`` steps K copies of the env side by side
and speaks the batched-env interface, ``envs.contract.BatchedEnv`` (``obs [K, N, O]``,
``state [K, S]``, ``avail [K, N, A]``, ``reward [K]``, ``done [K]``, ``info``), with every
``info`` key the contract names. How the two worlds meet:

- agents: the fixed order of ``possible_agents``; N = their number.
- observations: flattened by ``gymnasium.spaces.flatten`` (Box raveled, Discrete one-hot,
  Dict and Tuple joined); a Dict with an ``"observation"`` entry (PettingZoo's way to pass an
  action mask beside it) contributes that entry only. Every agent's vector is zero-padded to
  the largest size, so that teams with different observations share one array.
- actions: every agent needs a Discrete space; A is the largest. Action masks come from a
  Dict observation's ``"action_mask"`` or from ``infos[agent]["action_mask"]``; without one all
  of the agent's actions are available. Actions beyond an agent's own space are unavailable.
- agents that have left (died) observe zeros and may only take action 0, which the adapter
  does not pass on: the batched-env convention for "dead" (only action 0 available).
- state: the env's ``state()`` where it has one that works, else the concatenated padded
  observations.
- reward: the team reward is the mean over the agents that acted (``team_reward="mean"``,
  right when every agent gets the same shared reward, as in envs.combat) or their sum
  (``team_reward="sum"``).
- episode ends: an episode is over when no agent is left. It counts as truncated when an agent
  was truncated on the last step, else as terminated, so a learner bootstraps only the former.
  ``info["won"]`` is true when the env reports ``infos[agent]["won"]``.
- finished envs reset themselves in the same step, with the finished episode's last frame in
  ``info["final_obs"]``, ``["final_state"]``, ``["final_avail"]`` (as CombatEnv does).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

TEAM_REWARDS = ("mean", "sum")


def _observation_part(space: spaces.Space) -> spaces.Space:
    """The part of an observation space that is the observation (a masked Dict's "observation")."""
    if isinstance(space, spaces.Dict) and "observation" in space.spaces:
        return space.spaces["observation"]
    return space


def _flat_size(space: spaces.Space) -> int:
    try:
        return int(spaces.flatdim(space))
    except (ValueError, NotImplementedError):  # Sequence, Graph and other spaces of no fixed size
        raise ValueError(f"unsupported observation space {space}: the adapter takes spaces of a fixed flat size "
                         "(Box, Discrete, MultiDiscrete, MultiBinary, and Dict or Tuple of them)") from None


# Not SuperSuit's padding and dead-agent wrappers (3.11): pad_observations_v0 takes only all-Box or
# all-Discrete teams, pad_action_space_v0 turns extra actions into action 0 where these are masked,
# and black_death_v3 (Box only) gives gone agents reward 0, which would lower the mean team reward;
# padding here is writing each flat vector into a zeroed row.


class PettingZooBatchEnv:
    """K copies of a PettingZoo ParallelEnv in the batched-env interface (see the module docstring)."""

    def __init__(self, make_env: Callable[[], Any], num_envs: int = 1, seed: int | None = None,
                 team_reward: str = "mean", episode_limit: int | None = None) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if team_reward not in TEAM_REWARDS:
            raise ValueError(f"team_reward must be one of {TEAM_REWARDS}, got {team_reward!r}")
        self.envs = [make_env() for _ in range(num_envs)]
        first = self.envs[0]
        if not hasattr(first, "possible_agents") or not hasattr(first, "step"):
            raise ValueError(f"{type(first).__name__} is not a PettingZoo ParallelEnv (no possible_agents/step)")
        self.agents: list[str] = list(first.possible_agents)
        self.num_envs, self.n_agents, self.team_reward = int(num_envs), len(self.agents), team_reward
        action_sizes, obs_sizes = [], []
        self._obs_spaces = []
        for agent in self.agents:
            action_space = first.action_space(agent)
            if not isinstance(action_space, spaces.Discrete):
                raise ValueError(f"agent {agent!r} has action space {action_space}: vbc.py needs Discrete actions")
            action_sizes.append(int(action_space.n))
            obs_space = _observation_part(first.observation_space(agent))
            self._obs_spaces.append(obs_space)
            obs_sizes.append(_flat_size(obs_space))
        self._action_sizes = np.array(action_sizes)
        self.n_actions = int(max(action_sizes))
        self.obs_dim = int(max(obs_sizes))
        self._has_state = self._state_works(first)
        self._state_space = first.state_space if self._has_state else None
        self.state_dim = spaces.flatdim(self._state_space) if self._has_state else self.n_agents * self.obs_dim
        limit = episode_limit or getattr(first, "max_cycles", None) or getattr(first.unwrapped, "max_cycles", None)
        self.episode_limit = int(limit) if limit else 0  # 0: unknown
        self._rng = np.random.default_rng(seed)
        self._obs = np.zeros((self.num_envs, self.n_agents, self.obs_dim), dtype=np.float32)
        self._state = np.zeros((self.num_envs, self.state_dim), dtype=np.float32)
        self._avail = np.zeros((self.num_envs, self.n_agents, self.n_actions), dtype=bool)
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._episode_metrics: dict[str, np.ndarray] = {}
        self._metric_reduce: dict[str, str] = {}
        self.reset(seed)

    @staticmethod
    def _state_works(env: Any) -> bool:
        if not hasattr(env, "state_space"):
            return False
        try:
            env.reset(seed=0)
            env.state()
            return True
        except (NotImplementedError, AttributeError, TypeError):
            return False

    # ------------------------------------------------------------------ episode control
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        for e in range(self.num_envs):
            self._reset_env(e)
        return self._obs.copy(), self._state.copy(), self._avail.copy()

    def _reset_env(self, e: int) -> None:
        observations, infos = self.envs[e].reset(seed=int(self._rng.integers(2**31 - 1)))
        self._steps[e] = 0
        for total in self._episode_metrics.values():
            total[e] = 0.0
        self._write(e, observations, infos, set(self.envs[e].agents))

    def _write(self, e: int, observations: dict, infos: dict, present: set[str]) -> None:
        """Fill row e of the obs/state/avail arrays from one env's dicts; agents not in
        ``present`` are written as gone."""
        env = self.envs[e]
        self._obs[e] = 0.0
        self._avail[e] = False
        for i, agent in enumerate(self.agents):
            if agent not in observations or agent not in present:
                self._avail[e, i, 0] = True  # gone: the batched-env sign of a dead agent
                continue
            raw = observations[agent]
            mask = None
            if isinstance(raw, dict) and "observation" in raw:
                mask = raw.get("action_mask")
                raw = raw["observation"]
            if mask is None:
                mask = (infos.get(agent) or {}).get("action_mask")
            flat = spaces.flatten(self._obs_spaces[i], raw)
            self._obs[e, i, : flat.size] = flat
            n = self._action_sizes[i]
            self._avail[e, i, :n] = True if mask is None else np.asarray(mask, dtype=bool)[:n]
        if self._has_state:
            self._state[e] = spaces.flatten(self._state_space, env.state())
        else:
            self._state[e] = self._obs[e].ravel()

    # Per-step metrics of an env (override): name -> (value, "mean" or "sum" over the episode).
    # Each is reported per step in info[name] and, where an episode ended, as info["episode_" + name].
    def step_metrics(self, env: Any) -> dict[str, tuple[float, str]]:
        return {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.n_agents):
            raise ValueError(f"actions must have shape (num_envs, n_agents) = {(self.num_envs, self.n_agents)}, "
                             f"got {actions.shape}")
        if not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be integers, got dtype {actions.dtype}")
        ok = np.take_along_axis(self._avail, np.clip(actions, 0, self.n_actions - 1)[..., None], 2)[..., 0]
        ok &= (actions >= 0) & (actions < self.n_actions)
        if not ok.all():
            e, i = np.argwhere(~ok)[0]
            raise ValueError(f"env {e}, agent {self.agents[i]}: action {actions[e, i]} is not available; "
                             f"available: {np.flatnonzero(self._avail[e, i]).tolist()}")
        E = self.num_envs
        reward = np.zeros(E, dtype=np.float32)
        done, truncated, won = np.zeros(E, bool), np.zeros(E, bool), np.zeros(E, bool)
        final_obs, final_state, final_avail = self._obs.copy(), self._state.copy(), self._avail.copy()
        metrics: dict[str, np.ndarray] = {}
        for e, env in enumerate(self.envs):
            acting = [a for a in self.agents if a in env.agents]
            joint = {a: int(actions[e, self.agents.index(a)]) for a in acting}
            observations, rewards, terminations, truncations, infos = env.step(joint)
            values = [float(rewards.get(a, 0.0)) for a in acting]
            reward[e] = (np.mean(values) if self.team_reward == "mean" else np.sum(values)) if values else 0.0
            self._steps[e] += 1
            for name, (value, how) in self.step_metrics(env).items():
                if name not in metrics:
                    metrics[name] = np.zeros(E)
                    metrics["episode_" + name] = np.full(E, np.nan)
                metrics[name][e] = value
                total = self._episode_metrics.setdefault(name, np.zeros(E))
                total[e] += value
                self._metric_reduce[name] = how
            won[e] = any(bool((infos.get(a) or {}).get("won", False)) for a in acting)
            # The episode's last frame holds every agent that acted; the next step's, those still in
            # (written again only where someone left: flattening and state() are much of a step's cost).
            self._write(e, observations, infos, set(acting))
            final_obs[e], final_state[e], final_avail[e] = self._obs[e], self._state[e], self._avail[e]
            if set(env.agents) != set(acting):
                self._write(e, observations, infos, set(env.agents))
            if not env.agents:
                done[e] = True
                truncated[e] = any(bool(truncations.get(a, False)) for a in acting)
                for name, total in self._episode_metrics.items():
                    n = self._steps[e] if self._metric_reduce[name] == "mean" else 1
                    metrics["episode_" + name][e] = total[e] / n
                    total[e] = 0.0
        info = {"won": won, "truncated": truncated, "terminated": done & ~truncated,
                "episode_length": self._steps.copy(), "final_obs": final_obs, "final_state": final_state,
                "final_avail": final_avail, **metrics}
        for e in np.flatnonzero(done):
            self._reset_env(e)
        return self._obs.copy(), self._state.copy(), self._avail.copy(), reward, done, info

    def close(self) -> None:
        for env in self.envs:
            env.close()
