"""Predator-prey: mpe2's simple_tag, 3 predators against 3 prey among 2 obstacles by default.

One team learns; the other is played by a heuristic: predators chase the nearest prey, prey
flee the nearest predator (and turn back towards the centre near the edge, where mpe2 starts
to penalise them). ``PredatorPreyEnv(team="predators")`` (the default) trains the predators
against heuristic prey; ``team="prey"`` the other way round (on the command line:
``--env predator_prey --env-kwargs '{"team": "prey"}'``). ``opponent`` may instead be a policy
for the other team: a function ``(n_agents, obs_dim, n_actions) -> policy`` called once per game,
the policy having ``act(obs [1, n, O], avail [1, n, A]) -> actions [1, n]`` and ``reset(done [1])``.
vbc.py builds one from a saved model of any method trained on that team when ``--env-kwargs``
names its file (``'{"opponent": "RUN/model.pt"}'``, ``vbc.make_env``): loading model files is
the trainer's business, not the env's.

The learning team's reward is the mean of its agents' mpe2 rewards (predators: +10 each per
catch, shared; prey: -10 per catch and the boundary penalty). ``info["catches"]`` counts the
touching predator-prey pairs per step and ``info["episode_catches"]`` per episode.
Discrete actions: 0 no-op, 1 left, 2 right, 3 down, 4 up.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from pettingzoo import ParallelEnv

from envs.pettingzoo_adapter import PettingZooBatchEnv

TEAMS = ("predators", "prey")
ACTION_DIRECTIONS = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
EDGE = 0.8  # beyond this |x| or |y|, fleeing prey head back (mpe2 penalises prey beyond 0.9)


class TeamPolicy(Protocol):
    """What plays the other team when it is not the heuristic (e.g. vbc.GreedyPolicy)."""

    def act(self, obs: np.ndarray, avail: np.ndarray) -> np.ndarray: ...

    def reset(self, done: np.ndarray) -> None: ...


Opponent = str | Callable[[int, int, int], TeamPolicy]  # "heuristic", or (n_agents, obs_dim, n_actions) -> policy


def heuristic_actions(positions: np.ndarray, is_predator: np.ndarray) -> np.ndarray:
    """One action per agent: predators push towards the nearest prey, prey away from the
    nearest predator (plus back towards the centre near the edge). positions [n, 2]."""
    actions = np.zeros(len(positions), dtype=np.int64)
    for i, pos in enumerate(positions):
        others = positions[is_predator != is_predator[i]]
        if len(others) == 0:
            continue
        nearest = others[np.linalg.norm(others - pos, axis=1).argmin()]
        direction = nearest - pos if is_predator[i] else pos - nearest
        if not is_predator[i]:
            direction = direction / max(np.linalg.norm(direction), 1e-9)
            direction = direction - np.where(np.abs(pos) > EDGE, np.sign(pos), 0.0) * 2.0
        actions[i] = int(np.argmax(ACTION_DIRECTIONS[1:] @ direction)) + 1
    return actions


class TeamView(ParallelEnv):
    """A simple_tag ParallelEnv of one team's agents; the other team acts by the heuristic."""

    metadata = {"name": "predator_prey_team_v0"}

    def __init__(self, team: str = "predators", n_predators: int = 3, n_prey: int = 3, n_obstacles: int = 2,
                 max_cycles: int = 25, opponent: Opponent = "heuristic") -> None:
        if team not in TEAMS:
            raise ValueError(f"team must be one of {TEAMS}, got {team!r}")
        from mpe2 import simple_tag_v3  # imported on demand: mpe2 loads pygame

        self.inner = simple_tag_v3.parallel_env(num_good=n_prey, num_adversaries=n_predators,
                                                num_obstacles=n_obstacles, max_cycles=max_cycles,
                                                continuous_actions=False)
        self.team, self.max_cycles = team, max_cycles
        self.all_agents = list(self.inner.possible_agents)
        self._is_predator = np.array([a.startswith("adversary") for a in self.all_agents])
        mine = self._is_predator if team == "predators" else ~self._is_predator
        self.possible_agents = [a for a, m in zip(self.all_agents, mine, strict=True) if m]
        self.opponents = [a for a, m in zip(self.all_agents, mine, strict=True) if not m]
        self.agents: list[str] = []
        self.state_space = self.inner.state_space
        self.opponent_policy = None
        if isinstance(opponent, str) and opponent != "heuristic":
            raise ValueError(f"opponent must be 'heuristic' or a policy factory, got {opponent!r}; to play a saved "
                             "model, pass its file in --env-kwargs to vbc.py or eval/, or build the factory "
                             "with vbc.opponent_factory(path)")
        if callable(opponent):
            obs_dim = max(int(np.prod(self.inner.observation_space(a).shape)) for a in self.opponents)
            self.opponent_policy = opponent(len(self.opponents), obs_dim, 5)
            self._opponent_obs_dim = obs_dim
        self._observations: dict = {}

    def observation_space(self, agent: str) -> Any:
        return self.inner.observation_space(agent)

    def action_space(self, agent: str) -> Any:
        return self.inner.action_space(agent)

    def positions(self) -> np.ndarray:
        return np.array([a.state.p_pos for a in self.inner.unwrapped.world.agents])

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        observations, infos = self.inner.reset(seed=seed, options=options)
        self._observations = observations
        if self.opponent_policy is not None:
            self.opponent_policy.reset(np.ones(1, dtype=bool))
        self.agents = [a for a in self.possible_agents if a in self.inner.agents]
        return {a: observations[a] for a in self.agents}, {a: infos.get(a, {}) for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        joint = dict(zip(self.opponents, self.opponent_actions(), strict=True))
        joint = {a: action for a, action in joint.items() if a in self.inner.agents}
        joint.update(actions)
        observations, rewards, terminations, truncations, infos = self.inner.step(joint)
        self._observations = observations
        acting = list(self.agents)
        self.agents = [a for a in self.possible_agents if a in self.inner.agents]
        pick = lambda d: {a: d[a] for a in acting if a in d}  # noqa: E731
        return pick(observations), pick(rewards), pick(terminations), pick(truncations), pick(infos)

    def opponent_actions(self) -> list[int]:
        """The other team's actions now: the heuristic's, or the saved model's."""
        if self.opponent_policy is None:
            heuristic = heuristic_actions(self.positions(), self._is_predator)
            return [int(heuristic[self.all_agents.index(a)]) for a in self.opponents]
        obs = np.zeros((1, len(self.opponents), self._opponent_obs_dim), dtype=np.float32)
        for k, a in enumerate(self.opponents):
            if a in self._observations:
                flat = np.asarray(self._observations[a], dtype=np.float32).ravel()
                obs[0, k, : flat.size] = flat
        avail = np.ones((1, len(self.opponents), 5), dtype=bool)
        return [int(x) for x in self.opponent_policy.act(obs, avail)[0]]

    def state(self) -> np.ndarray:
        return self.inner.state()

    def close(self) -> None:
        self.inner.close()


def catches(positions: np.ndarray, sizes: np.ndarray, is_predator: np.ndarray) -> int:
    """Touching (predator, prey) pairs."""
    pred, prey = positions[is_predator], positions[~is_predator]
    d = np.linalg.norm(pred[:, None] - prey[None], axis=-1)
    return int((d < sizes[is_predator][:, None] + sizes[~is_predator][None]).sum())


class PredatorPreyEnv(PettingZooBatchEnv):
    """``num_envs`` predator-prey games, one team learning (see the module docstring)."""

    def __init__(self, num_envs: int = 1, seed: int | None = None, team: str = "predators", n_predators: int = 3,
                 n_prey: int = 3, n_obstacles: int = 2, max_cycles: int = 25, opponent: Opponent = "heuristic") -> None:
        if team not in TEAMS:
            raise ValueError(f"team must be one of {TEAMS}, got {team!r}")
        super().__init__(lambda: TeamView(team, n_predators, n_prey, n_obstacles, max_cycles, opponent),
                         num_envs=num_envs, seed=seed, team_reward="mean", episode_limit=max_cycles)

    def step_metrics(self, env: TeamView) -> dict[str, tuple[float, str]]:
        world = env.inner.unwrapped.world
        sizes = np.array([a.size for a in world.agents])
        return {"catches": (float(catches(env.positions(), sizes, env._is_predator)), "sum")}
