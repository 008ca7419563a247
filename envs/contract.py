"""The batched-env contract: what vbc.py needs from an env, written once.

A batched env runs E copies of a cooperative N-agent game side by side, as arrays
(``BatchedEnv`` below). ``envs.combat.CombatEnv``, ``envs.signal.SignalEnv`` and the PettingZoo
adapter's envs keep it in full; a user's env given to ``envs.make`` as ``"module:factory"``
needs only what ``BatchedEnv`` and ``REQUIRED_INFO`` name, and is wrapped in
``WithDerivedInfo``, which checks it when it is built and derives the rest of ``info``.

Conventions:

- ``reset(seed=None)`` starts every copy anew (``seed`` reseeds the env when given) and
  returns ``obs`` float32 ``[E, N, obs_dim]``, ``state`` float32 ``[E, state_dim]`` and
  ``avail`` bool ``[E, N, n_actions]``, the actions each agent may take.
- ``step(actions)`` takes int ``[E, N]`` (each an available action) and returns ``obs, state,
  avail, reward`` float32 ``[E]`` (the team's), ``done`` bool ``[E]`` and ``info``, a dict of
  ``[E]`` arrays.
- Autoreset: where ``done[e]``, copy e has already started its next episode in the same step:
  ``reward[e]`` is the finished episode's last reward, ``obs[e]``, ``state[e]``, ``avail[e]``
  belong to the next one.
- A dead agent (or one that has left) has only action 0 available.
- ``episode_limit`` (optional, not in the Protocol): the most steps an episode lasts. vbc.py
  sizes its episode arrays by it; without it they start at 64 steps and grow as needed.

``info`` keys, per copy:

- required: ``won`` bool (vbc.py's win rate) and ``truncated`` bool (the episode was cut off,
  by a time limit, not ended by the game: the learner bootstraps from its final frame).
- derived where the env does not give them (``WithDerivedInfo``):
  ``episode_length`` int, the steps of the episode that ended (counted since the last reset or
  done); ``terminated`` bool, ``done and not truncated``; ``final_obs``, ``final_state``,
  ``final_avail``, the frame after a finished episode's last step (rows that did not finish
  equal the returned ones). A terminated episode is never bootstrapped from, so the returned
  frame stands in for its final one. A truncated episode's final frame is lost to the
  autoreset and cannot be derived: without ``final_*`` such an episode is learned as if it had
  terminated (``terminated`` True: no bootstrap, a bias towards ending early), with a warning.
- optional: ``episode_<metric>`` float, an env's own per-episode figure (NaN where no episode
  ended), reported by evaluations as a ``metric`` column (navigation's ``episode_distance``);
  any other key is passed through.
"""

from __future__ import annotations

import warnings
from typing import Any, Protocol

import numpy as np

REQUIRED_ATTRIBUTES = ("num_envs", "n_agents", "n_actions", "obs_dim", "state_dim")
REQUIRED_METHODS = ("reset", "step")
REQUIRED_INFO = ("won", "truncated")
FINAL_FRAME = ("final_obs", "final_state", "final_avail")
DERIVED_INFO = ("episode_length", "terminated", *FINAL_FRAME)

StepResult = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]


class BatchedEnv(Protocol):
    """E copies of an N-agent game as arrays (see the module docstring for shapes and ``info``)."""

    num_envs: int
    n_agents: int
    n_actions: int
    obs_dim: int
    state_dim: int

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """obs [E, N, O] float32, state [E, S] float32, avail [E, N, A] bool."""
        ...

    def step(self, actions: np.ndarray) -> StepResult:
        """obs, state, avail, reward [E] float32, done [E] bool, info (dict of [E] arrays)."""
        ...


def missing_members(env: Any) -> list[str]:
    """The attributes and methods of ``BatchedEnv`` that ``env`` lacks."""
    return [name for name in REQUIRED_ATTRIBUTES + REQUIRED_METHODS if not hasattr(env, name)]


class WithDerivedInfo:
    """A user's batched env, checked against the contract when built, whose ``info`` gains what
    the learner needs beyond ``REQUIRED_INFO`` (see the module docstring).

    Building it takes one step of the env (each agent's first available action) to check the
    shapes and ``info`` keys, then resets the env. Arrays are given the contract's dtypes
    (float32 observations, states and rewards, bool masks and dones). Unknown attributes are
    looked up on the inner env (``episode_limit``, ``close``, ...).
    """

    def __init__(self, env: Any, name: str) -> None:
        self.env, self.name = env, name
        missing = missing_members(env)
        if missing:
            raise ValueError(f"env {name!r} lacks {', '.join(missing)} (a batched env needs "
                             f"{', '.join(REQUIRED_ATTRIBUTES + REQUIRED_METHODS)})")
        for attribute in REQUIRED_ATTRIBUTES:
            value = getattr(env, attribute)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"env {name!r}: {attribute} must be a positive integer, got {value!r}")
            setattr(self, attribute, int(value))
        self._steps = np.zeros(self.num_envs, dtype=np.int64)  # of each copy's running episode
        self._warned_lost_frame = False
        self._check_by_one_step()

    def __getattr__(self, name: str) -> Any:
        env = self.__dict__.get("env")
        if env is None or name.startswith("__"):
            raise AttributeError(name)
        return getattr(env, name)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._steps[:] = 0
        return _as_frame(*self.env.reset(seed=seed))

    def step(self, actions: np.ndarray) -> StepResult:
        obs, state, avail, reward, done, info = self.env.step(actions)
        obs, state, avail = _as_frame(obs, state, avail)
        done = np.asarray(done, dtype=bool)
        info = self._complete(info, obs, state, avail, done)
        return obs, state, avail, np.asarray(reward, dtype=np.float32), done, info

    def _complete(self, info: dict, obs: np.ndarray, state: np.ndarray, avail: np.ndarray,
                  done: np.ndarray) -> dict[str, np.ndarray]:
        """``info`` with the derived keys the env left out."""
        missing = [key for key in REQUIRED_INFO if key not in info]
        if missing:
            raise ValueError(f"env {self.name!r}: step()'s info lacks {', '.join(map(repr, missing))} (required: "
                             f"{', '.join(REQUIRED_INFO)}; derived where absent: {', '.join(DERIVED_INFO)})")
        info = dict(info)
        truncated = np.asarray(info["truncated"], dtype=bool)
        self._steps += 1
        info.setdefault("episode_length", self._steps.copy())
        self._steps[done] = 0
        absent = [key for key in FINAL_FRAME if key not in info]
        if not absent:
            lost = np.zeros_like(done)
        elif len(absent) < len(FINAL_FRAME):
            raise ValueError(f"env {self.name!r}: info lacks {', '.join(absent)} but has the rest of "
                             f"{', '.join(FINAL_FRAME)}: give all three or none")
        else:
            info["final_obs"], info["final_state"], info["final_avail"] = obs.copy(), state.copy(), avail.copy()
            lost = done & truncated
        info["terminated"] = np.asarray(info.get("terminated", done & ~truncated), dtype=bool) | lost
        if lost.any() and not self._warned_lost_frame:
            self._warned_lost_frame = True
            warnings.warn(f"env {self.name!r} truncated an episode without info['final_obs'], ['final_state'] and "
                          "['final_avail']: such episodes are learned as if they had terminated (no bootstrap); "
                          "give the finished episode's final frame to bootstrap them", RuntimeWarning, stacklevel=3)
        return info

    def _check_by_one_step(self) -> None:
        """A clear error if reset() or step() break the contract's shapes or ``info`` keys."""
        E = self.num_envs
        frame = self.env.reset()
        if not isinstance(frame, tuple) or len(frame) != 3:
            raise ValueError(f"env {self.name!r}: reset() must return (obs, state, avail), got {_described(frame)}")
        obs, state, avail = frame
        self._check_frame(obs, state, avail, "reset()")
        avail = np.asarray(avail, dtype=bool)
        if not avail.any(-1).all():
            raise ValueError(f"env {self.name!r}: every agent needs an available action (a dead one: only action 0)")
        result = self.env.step(avail.argmax(-1))  # each agent's first available action
        if not isinstance(result, tuple) or len(result) != 6:
            raise ValueError(f"env {self.name!r}: step() must return (obs, state, avail, reward, done, info), "
                             f"got {_described(result)}")
        obs, state, avail, reward, done, info = result
        self._check_frame(obs, state, avail, "step()")
        self._check_shape("step()'s reward", reward, (E,), "[num_envs]")
        self._check_shape("step()'s done", done, (E,), "[num_envs]")
        if not isinstance(info, dict):
            raise ValueError(f"env {self.name!r}: step()'s info must be a dict of [num_envs] arrays, "
                             f"got {type(info).__name__}")
        for key in REQUIRED_INFO:
            if key in info:  # (a missing one is named by _complete)
                self._check_shape(f"info[{key!r}]", info[key], (E,), "[num_envs]")
        self._complete(info, *_as_frame(obs, state, avail), np.asarray(done, dtype=bool))
        self.reset()

    def _check_frame(self, obs: Any, state: Any, avail: Any, where: str) -> None:
        E, N = self.num_envs, self.n_agents
        self._check_shape(f"{where}'s obs", obs, (E, N, self.obs_dim), "[num_envs, n_agents, obs_dim]")
        self._check_shape(f"{where}'s state", state, (E, self.state_dim), "[num_envs, state_dim]")
        self._check_shape(f"{where}'s avail", avail, (E, N, self.n_actions), "[num_envs, n_agents, n_actions]")

    def _check_shape(self, what: str, value: Any, shape: tuple[int, ...], dims: str) -> None:
        if np.shape(value) != shape:
            raise ValueError(f"env {self.name!r}: {what} must have shape {dims} = {shape}, got {np.shape(value)}")


def _as_frame(obs: Any, state: Any, avail: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The contract's dtypes (float32, float32, bool); no copy where they are already."""
    return np.asarray(obs, dtype=np.float32), np.asarray(state, dtype=np.float32), np.asarray(avail, dtype=bool)


def _described(value: Any) -> str:
    """What an env returned, for an error: its type, and its length if a tuple."""
    return f"a tuple of {len(value)}" if isinstance(value, tuple) else type(value).__name__
