"""Environments in the batched-env interface that vbc.py trains on.

``make(name, num_envs=..., seed=...)`` returns a batched env; ``names()`` lists the names.
The interface (see ``envs.combat.CombatEnv`` for the full contract)::

    env.num_envs, env.n_agents, env.n_actions, env.obs_dim, env.state_dim, env.episode_limit
    obs, state, avail = env.reset(seed=None)        # [E, N, O] f32, [E, S] f32, [E, N, A] bool
    obs, state, avail, reward, done, info = env.step(actions)   # actions int [E, N]
"""

from __future__ import annotations

from typing import Any

from envs.combat import ALIASES, SCENARIOS, CombatEnv
from envs.signal import SignalEnv

OTHER_ENVS = {"signal": SignalEnv}  # tiny envs of this project's own, for tests and teaching


def names() -> list[str]:
    """Every name ``make`` accepts."""
    return list(SCENARIOS) + list(ALIASES) + list(OTHER_ENVS)


def canonical_name(name: str) -> str:
    """The env's own name for ``name`` (aliases such as "corridor" resolved); a ValueError if unknown."""
    if name not in names():
        raise ValueError(f"unknown env {name!r}; known envs: {', '.join(names())}")
    return ALIASES.get(name, name)


def make(name: str, num_envs: int = 1, seed: int | None = None, **kwargs: Any) -> CombatEnv | SignalEnv:
    """A batched env of ``num_envs`` copies of ``name``; a ValueError lists the known names."""
    canonical_name(name)
    if name in OTHER_ENVS:
        return OTHER_ENVS[name](num_envs=num_envs, seed=seed, **kwargs)
    return CombatEnv(name, num_envs=num_envs, seed=seed, **kwargs)
