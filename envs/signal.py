"""The signal game: a tiny batched env that can be won only by communicating.

Each step a hidden symbol (one of ``n_symbols``) is drawn. Agent 0, the scout, sees it as a
one-hot vector; the other agents see nothing but the time left. Every agent but the scout must
name the symbol (action k = "the symbol is k"); the scout's own action does not matter. The
team reward of a step is the fraction of guessers who named it, over ``episode_limit`` steps,
so a perfect episode returns ``episode_limit``; an episode is won when every guess was right.

Without communication a guesser can only guess: each perfect step has probability
``(1 / n_symbols) ** (N - 1)``. With it, the scout's message tells them the symbol, and only
the scout has anything worth saying, so VBC should learn that the guessers ask and only the
scout replies: beta = (N - 1) / (N (N - 1)) = 1 / N of the pairs.
"""

from __future__ import annotations

import numpy as np


class SignalEnv:
    """A batch of ``num_envs`` signal games (see the module docstring), in the batched-env interface."""

    def __init__(self, num_envs: int = 1, seed: int | None = None, n_agents: int = 3, n_symbols: int = 3,
                 episode_limit: int = 4) -> None:
        if n_agents < 2:
            raise ValueError(f"the signal game needs at least 2 agents (a scout and a guesser), got {n_agents}")
        if n_symbols < 2:
            raise ValueError(f"n_symbols must be >= 2, got {n_symbols}")
        if num_envs < 1 or episode_limit < 1:
            raise ValueError("num_envs and episode_limit must be positive")
        self.num_envs, self.n_agents, self.n_actions = int(num_envs), int(n_agents), int(n_symbols)
        self.episode_limit = int(episode_limit)
        self.obs_dim = n_symbols + 1  # the symbol (scout only) and the fraction of time left
        self.state_dim = n_symbols + 1
        self._rng = np.random.default_rng(seed)
        self.steps = np.zeros(self.num_envs, dtype=np.int64)
        self.symbol = np.zeros(self.num_envs, dtype=np.int64)
        self.correct_steps = np.zeros(self.num_envs, dtype=np.int64)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.steps[:] = 0
        self.correct_steps[:] = 0
        self.symbol = self._rng.integers(self.n_actions, size=self.num_envs)
        return self._observe()

    def _observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        E, N, A = self.num_envs, self.n_agents, self.n_actions
        obs = np.zeros((E, N, self.obs_dim), dtype=np.float32)
        obs[np.arange(E), 0, self.symbol] = 1.0
        obs[:, :, -1] = (1.0 - self.steps / self.episode_limit)[:, None]
        state = obs[:, 0].copy()
        avail = np.ones((E, N, A), dtype=bool)
        return obs, state, avail

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.n_agents):
            raise ValueError(f"actions must have shape (num_envs, n_agents) = {(self.num_envs, self.n_agents)}, "
                             f"got {actions.shape}")
        if not np.issubdtype(actions.dtype, np.integer) or (actions < 0).any() or (actions >= self.n_actions).any():
            raise ValueError(f"actions must be integers in 0..{self.n_actions - 1}")
        right = actions[:, 1:] == self.symbol[:, None]
        reward = right.mean(1).astype(np.float32)
        self.correct_steps += right.all(1)
        self.steps += 1
        done = self.steps >= self.episode_limit
        info = {"won": done & (self.correct_steps == self.steps), "terminated": done.copy(),
                "truncated": np.zeros(self.num_envs, dtype=bool), "episode_length": self.steps.copy()}
        self.symbol = self._rng.integers(self.n_actions, size=self.num_envs)
        obs, state, avail = self._observe()  # before the reset below: the final frame of finished games
        info["final_obs"], info["final_state"], info["final_avail"] = obs.copy(), state.copy(), avail.copy()
        if done.any():  # auto-reset, as CombatEnv does
            self.steps[done] = 0
            self.correct_steps[done] = 0
            obs, state, avail = self._observe()
        return obs, state, avail, reward, done, info

    def close(self) -> None:
        """Nothing to release."""
