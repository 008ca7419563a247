"""Environments in the batched-env interface that vbc.py trains on.

``make(name, num_envs=..., seed=...)`` returns a batched env; ``names()`` lists the names.
The interface, written once as ``envs.contract.BatchedEnv`` (shapes, autoreset, ``info``)::

    env.num_envs, env.n_agents, env.n_actions, env.obs_dim, env.state_dim  (env.episode_limit optional)
    obs, state, avail = env.reset(seed=None)        # [E, N, O] f32, [E, S] f32, [E, N, A] bool
    obs, state, avail, reward, done, info = env.step(actions)   # actions int [E, N]

A user's own env is ``make("package.module:factory")``; see ``make_from_factory``.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from envs.combat import ALIASES, SCENARIOS, CombatEnv, get_scenario
from envs.combat.units import UNIT_FIGURES
from envs.contract import BatchedEnv, WithDerivedInfo, missing_members
from envs.signal import SignalEnv


def _navigation_env() -> type:
    from envs.navigation import NavigationEnv  # imported on demand: mpe2 loads pygame

    return NavigationEnv


def _predator_prey_env() -> type:
    from envs.predator_prey import PredatorPreyEnv

    return PredatorPreyEnv


# The other envs by name, each as a function that returns its class (imported when first made).
OTHER_ENVS = {"signal": lambda: SignalEnv,  # a tiny env of this project's own, for tests and teaching
              "navigation": _navigation_env, "predator_prey": _predator_prey_env}


def env_class(name: str) -> type:
    """The class ``make`` builds for ``name`` (a known env, not a factory)."""
    canonical = canonical_name(name)
    return OTHER_ENVS[canonical]() if canonical in OTHER_ENVS else CombatEnv


def _options(cls: type) -> dict[str, Any]:
    """An env class's options (its constructor's parameters but the batch's own) and their defaults."""
    parameters = inspect.signature(cls).parameters
    return {n: p.default for n, p in parameters.items() if n not in ("scenario", "num_envs", "seed")}


def default_options(name: str) -> dict[str, Any]:
    """The options ``make(name)`` takes and their defaults ({} for a user's factory)."""
    return {} if ":" in name else _options(env_class(name))


def check_options(env_name: str, env_class: type, options: dict[str, Any]) -> None:
    """A ValueError that names the options ``env_class`` takes, if ``options`` has another."""
    allowed = list(_options(env_class))
    unknown = [k for k in options if k not in allowed]
    if unknown:
        raise ValueError(f"unknown option {', '.join(map(repr, unknown))} for env {env_name!r}; "
                         f"its options: {', '.join(allowed)}")


def names() -> list[str]:
    """Every name ``make`` accepts."""
    return list(SCENARIOS) + list(ALIASES) + list(OTHER_ENVS)


def combat_names() -> list[str]:
    """The names of the combat scenarios (aliases included): what envs.combat simulates."""
    return list(SCENARIOS) + list(ALIASES)


def terrain_names() -> list[str]:
    """The combat scenarios (aliases included) whose map has terrain: where the ``terrain`` option matters."""
    return [name for name in combat_names() if get_scenario(name).terrain]


def unit_figures_names() -> list[str]:
    """The combat scenarios (aliases included) with a unit whose figures differ between the sets of
    ``unit_figures``: the battles of stalkers, marauders, medivacs and hydralisks."""
    return [name for name in combat_names() if get_scenario(name).depends_on_unit_figures]


def same_battle(name: str, option: str, value: Any, other: Any) -> bool:
    """Whether two values of env ``name``'s ``option`` play the same battle: equal values, or two sets
    of ``unit_figures`` that give its units the same figures (6h_vs_8z's under "smac" and "liberty")."""
    if value == other:
        return True
    return (option == "unit_figures" and name in combat_names() and value in UNIT_FIGURES and other in UNIT_FIGURES
            and get_scenario(name).same_units(value, other))


def layout_names() -> list[str]:
    """The combat scenarios (aliases included) whose layout the ``layout`` option changes: 6h_vs_8z, whose
    SMAC map is a walled arena where the simulator first had an open map."""
    return [name for name in combat_names() if get_scenario(name).open_layout]


def canonical_name(name: str) -> str:
    """The env's own name for ``name`` (aliases such as "corridor" resolved); a ValueError if unknown."""
    if ":" in name:  # a user's factory, "package.module:function"
        return name
    if name not in names():
        raise ValueError(f"unknown env {name!r}; known envs: {', '.join(names())}")
    return ALIASES.get(name, name)


def make(name: str, num_envs: int = 1, seed: int | None = None, **kwargs: Any) -> BatchedEnv:
    """A batched env of ``num_envs`` copies of ``name``; a ValueError lists the known names."""
    canonical_name(name)
    if ":" in name:
        return make_from_factory(name, num_envs, seed, **kwargs)
    cls = env_class(name)
    check_options(name, cls, kwargs)
    if cls is CombatEnv:
        return CombatEnv(name, num_envs=num_envs, seed=seed, **kwargs)
    return cls(num_envs=num_envs, seed=seed, **kwargs)


def make_from_factory(spec: str, num_envs: int = 1, seed: int | None = None, **kwargs: Any) -> BatchedEnv:
    """A user's env from ``"package.module:factory"``.

    ``factory(**kwargs)`` is also given ``num_envs`` and ``seed`` where its signature names
    them. It returns either a PettingZoo ParallelEnv, which is then made ``num_envs`` times and
    batched by ``envs.pettingzoo_adapter`` (which seeds each copy at reset), or a batched env
    (``envs.contract.BatchedEnv``), which is checked and completed by
    ``envs.contract.WithDerivedInfo``; it must then hold ``num_envs`` copies.
    """
    module_name, _, attr = spec.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"cannot load env factory {spec!r}: {error}") from None
    given = {"num_envs": num_envs, "seed": seed}
    accepted = _named_parameters(factory)
    kwargs = {**kwargs, **{k: v for k, v in given.items() if k in accepted}}
    made = factory(**kwargs)
    if hasattr(made, "possible_agents"):
        from envs.pettingzoo_adapter import PettingZooBatchEnv

        made.close()
        return PettingZooBatchEnv(lambda: factory(**kwargs), num_envs=num_envs, seed=seed)
    missing = missing_members(made)
    if missing:
        raise ValueError(f"env factory {spec!r} returned {type(made).__name__}, which is neither a PettingZoo "
                         f"ParallelEnv nor a batched env (it lacks {', '.join(missing)})")
    env = WithDerivedInfo(made, spec)
    if env.num_envs != num_envs:
        raise ValueError(f"env factory {spec!r} made {env.num_envs} envs where {num_envs} were asked for: give it a "
                         "num_envs parameter (evaluation asks for --eval-episodes of them)")
    return env


def _named_parameters(factory: Any) -> set[str]:
    """The parameters ``factory`` names (not those a ``**kwargs`` would swallow)."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature
        return set()
    return {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
