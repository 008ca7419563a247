"""The PettingZoo ParallelEnv view of one battle: API conformance, determinism, agreement with
the batched CombatEnv, deaths, terminations and truncations, spaces, invalid actions."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from envs.combat import SCENARIOS, CombatEnv, CombatParallelEnv, parallel_env

NO_OP, STOP, ATTACK_0 = 0, 1, 6


def random_actions(env: CombatParallelEnv, obs: dict, rng: np.random.Generator) -> dict[str, int]:
    """A uniformly random available action for every acting agent."""
    return {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}


def index(agent: str) -> int:
    return int(agent.removeprefix("agent_"))


# ---------------------------------------------------------------------------- PettingZoo's own tests
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_parallel_api(scenario):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(parallel_env(scenario=scenario), num_cycles=200)
    # The API test reports soft failures (an agent missing from a dict, ...) as warnings.
    api_warnings = [str(w.message) for w in caught if w.filename.endswith("parallel_test.py")]
    assert api_warnings == []


@pytest.mark.parametrize("scenario", ["3m", "MMM", "3s_vs_4z", "6z_vs_24zerg"])
def test_parallel_seed(scenario):
    # The seed test samples actions without masks, so unavailable ones must become stop.
    parallel_seed_test(lambda: parallel_env(scenario=scenario, invalid_action="stop"), num_cycles=100)


# ---------------------------------------------------------------------------- determinism
def play(env: CombatParallelEnv, seed: int) -> list:
    """A whole episode with seeded random available actions: every step's outputs and state."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    trajectory = [(obs, env.state())]
    while env.agents:
        obs, rewards, terminations, truncations, infos = env.step(random_actions(env, obs, rng))
        trajectory.append((obs, rewards, terminations, truncations, infos, env.state()))
    return trajectory


def assert_same(a, b) -> None:
    """Nested dicts, tuples and lists of arrays and scalars are equal, types and dtypes included."""
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


@pytest.mark.parametrize("scenario", ["3m", "MMM", "3s5z"])
def test_same_seed_same_episode(scenario):
    first = play(parallel_env(scenario=scenario), seed=7)
    second = play(parallel_env(scenario=scenario), seed=7)
    assert len(first) > 2
    assert_same(first, second)


def test_different_seeds_different_starts():
    env = parallel_env(scenario="3m")
    env.reset(seed=1)
    s1 = env.state()
    env.reset(seed=2)
    assert not np.array_equal(s1, env.state())
    env.reset(seed=1)
    np.testing.assert_array_equal(s1, env.state())


# ---------------------------------------------------------------------------- agreement with CombatEnv
@pytest.mark.parametrize("scenario, seed", [("3m", 0), ("MMM", 1), ("2s3z", 2), ("3s_vs_4z", 3), ("6z_vs_24zerg", 4)])
def test_parallel_view_matches_batched_env(scenario, seed):
    par = parallel_env(scenario=scenario, seed=seed)
    batched = CombatEnv(scenario, num_envs=1, seed=seed)
    n = batched.n_agents
    assert par.possible_agents == [f"agent_{i}" for i in range(n)]

    obs, infos = par.reset(seed=seed)
    b_obs, b_state, b_avail = batched.reset(seed=seed)
    for a in par.agents:
        np.testing.assert_array_equal(obs[a]["observation"], b_obs[0, index(a)])
        np.testing.assert_array_equal(obs[a]["action_mask"], b_avail[0, index(a)])
    np.testing.assert_array_equal(par.state(), b_state[0])

    rng = np.random.default_rng(seed)
    steps = 0
    while par.agents:
        acting = list(par.agents)
        actions = random_actions(par, obs, rng)
        joint = np.full((1, n), NO_OP, dtype=np.int64)  # the dead (absent from the view) no-op
        for a, action in actions.items():
            joint[0, index(a)] = action
        obs, rewards, terminations, truncations, infos = par.step(actions)
        b_obs, b_state, b_avail, b_reward, b_done, b_info = batched.step(joint)
        steps += 1

        # The batched env auto-resets a finished battle: compare with its final frame.
        final_obs, final_avail = b_info["final_obs"][0], b_info["final_avail"][0]
        assert set(obs) == set(rewards) == set(terminations) == set(truncations) == set(infos) == set(acting)
        for a in acting:
            i = index(a)
            np.testing.assert_array_equal(obs[a]["observation"], final_obs[i])
            np.testing.assert_array_equal(obs[a]["action_mask"], final_avail[i].astype(np.int8))
            np.testing.assert_array_equal(infos[a]["action_mask"], final_avail[i].astype(np.int8))
            assert rewards[a] == float(b_reward[0])
            dead = bool(final_avail[i, NO_OP])
            assert terminations[a] == (bool(b_info["terminated"][0]) or dead)
            assert truncations[a] == (bool(b_info["truncated"][0]) and not dead)
            assert infos[a]["won"] == bool(b_info["won"][0])
        np.testing.assert_array_equal(par.state(), b_info["final_state"][0])

        alive = [f"agent_{i}" for i in range(n) if not final_avail[i, NO_OP]]
        assert par.agents == ([] if b_done[0] else alive)
        if not b_done[0]:  # while the battle runs the returned arrays are the final ones
            np.testing.assert_array_equal(b_obs, b_info["final_obs"])
            np.testing.assert_array_equal(b_state, b_info["final_state"])

    assert b_done[0]
    assert steps == b_info["episode_length"][0]


# ---------------------------------------------------------------------------- deaths and episode ends
def test_dead_agents_are_terminated_and_removed():
    env = parallel_env(scenario="3m")
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    removed_mid_battle: list[str] = []
    while env.agents:
        before = list(env.agents)
        obs, rewards, terminations, truncations, infos = env.step(random_actions(env, obs, rng))
        battle_over = not env.agents
        for a in before:
            dead = obs[a]["action_mask"].tolist() == [1] + [0] * (len(obs[a]["action_mask"]) - 1)
            if dead:
                assert terminations[a] and not truncations[a]
                assert a not in env.agents
                assert not obs[a]["observation"].any()  # a dead agent observes nothing
                if not battle_over:
                    removed_mid_battle.append(a)
                    with pytest.raises(ValueError, match=a):  # it can no longer act
                        env.step({a: NO_OP})
            elif not battle_over:
                assert not terminations[a] and not truncations[a]
                assert a in env.agents
    assert removed_mid_battle, "with this seed an agent should die before the battle ends"
    # This random play loses: the last agents die and the battle ends in a termination.
    assert all(terminations.values()) and not any(truncations.values())
    assert not any(info["won"] for info in infos.values())


def test_stepping_a_finished_battle_needs_a_reset():
    env = parallel_env(scenario="3m", episode_limit=2)
    env.reset(seed=0)
    for _ in range(2):
        env.step(dict.fromkeys(env.agents, STOP))
    assert env.agents == []
    with pytest.raises(ValueError, match="reset"):
        env.step({})
    obs, infos = env.reset(seed=0)
    assert env.agents == env.possible_agents
    assert set(obs) == set(infos) == set(env.possible_agents)


def test_episode_limit_is_a_truncation_not_a_termination():
    limit = 5
    env = parallel_env(scenario="3m", episode_limit=limit)
    env.reset(seed=0)
    for t in range(1, limit + 1):
        before = list(env.agents)
        obs, rewards, terminations, truncations, infos = env.step(dict.fromkeys(env.agents, STOP))
        assert set(terminations) == set(truncations) == set(before)
        assert not any(terminations.values())
        if t < limit:
            assert not any(truncations.values())
            assert env.agents == env.possible_agents
        else:
            assert all(truncations.values())
            assert not any(info["won"] for info in infos.values())
            assert env.agents == []


def test_a_won_battle_terminates_the_survivors():
    env = parallel_env(scenario="3m")
    env.reset(seed=0)
    battle = env._battle  # the view has no hand-building hook of its own
    for enemy in range(battle.n_agents, battle.n_units):
        battle.set_unit(0, enemy, hp=0.0)
    obs, rewards, terminations, truncations, infos = env.step(dict.fromkeys(env.agents, STOP))
    assert set(terminations) == set(env.possible_agents)
    assert all(terminations.values()) and not any(truncations.values())
    assert all(info["won"] for info in infos.values())
    assert all(r > 0 for r in rewards.values())  # the win bonus
    assert env.agents == []


# ---------------------------------------------------------------------------- spaces
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_observations_and_state_match_their_spaces(scenario):
    env = parallel_env(scenario=scenario)
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=0)
    assert env.state_space.shape == (env._battle.state_dim,)
    while True:
        for a, o in obs.items():
            space = env.observation_space(a)
            assert set(o) == {"observation", "action_mask"}
            assert o["observation"].dtype == np.float32
            assert o["observation"].shape == space["observation"].shape
            assert o["action_mask"].dtype == np.int8
            assert o["action_mask"].shape == space["action_mask"].shape == (env.action_space(a).n,)
            assert space.contains(o)
            np.testing.assert_array_equal(infos[a]["action_mask"], o["action_mask"])
        state = env.state()
        assert state.shape == env.state_space.shape
        assert state.dtype == np.float32
        assert env.state_space.contains(state)
        if not env.agents:
            break
        obs, _, _, _, infos = env.step(random_actions(env, obs, rng))


def test_spaces_are_the_same_objects_for_every_call():
    env = parallel_env(scenario="2s3z")
    for a in env.possible_agents:
        assert env.observation_space(a) is env.observation_space(a)
        assert env.action_space(a) is env.action_space(a)


# ---------------------------------------------------------------------------- invalid actions
def test_unavailable_action_raises_naming_the_agent():
    env = parallel_env(scenario="3m")
    obs, _ = env.reset(seed=0)
    assert not obs["agent_1"]["action_mask"][ATTACK_0]  # the enemy starts out of range
    state = env.state()
    with pytest.raises(ValueError, match=r"^agent_1: action 6 \(attack enemy 0\) is not available"):
        env.step({"agent_0": STOP, "agent_1": ATTACK_0, "agent_2": STOP})
    np.testing.assert_array_equal(env.state(), state)  # nothing happened
    env.step({"agent_0": STOP, "agent_1": STOP, "agent_2": STOP})  # and the battle goes on


def test_unavailable_action_becomes_stop_with_invalid_action_stop():
    lenient = parallel_env(scenario="3m", invalid_action="stop")
    strict = parallel_env(scenario="3m")
    lenient.reset(seed=0)
    strict.reset(seed=0)
    got = lenient.step({"agent_0": STOP, "agent_1": ATTACK_0, "agent_2": STOP})
    expected = strict.step({"agent_0": STOP, "agent_1": STOP, "agent_2": STOP})
    assert_same(got, expected)
    np.testing.assert_array_equal(lenient.state(), strict.state())


def test_actions_for_agents_that_are_not_acting_are_an_error():
    env = parallel_env(scenario="3m")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_7"):
        env.step({"agent_0": STOP, "agent_7": STOP})


def test_every_acting_agent_needs_an_action():
    env = parallel_env(scenario="3m")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"no action for acting agents \['agent_1', 'agent_2'\]"):
        env.step({"agent_0": STOP})


def test_an_agent_dying_at_the_episode_limit_is_terminated_not_truncated():
    env = parallel_env(scenario="3m", episode_limit=3)
    env.reset(seed=0)
    for _ in range(2):
        env.step(dict.fromkeys(env.agents, STOP))
    env._battle.set_unit(0, 0, hp=0.0)
    env._battle.observe()
    # Killed by hand between steps, so its only action is no-op (0).
    _, _, terminations, truncations, _ = env.step({"agent_0": 0, "agent_1": STOP, "agent_2": STOP})
    assert terminations["agent_0"] and not truncations["agent_0"]
    assert truncations["agent_1"] and not terminations["agent_1"]


# ---------------------------------------------------------------------------- rendering through the view
def test_render_through_the_view():
    assert parallel_env(scenario="3m").render() is None
    env = parallel_env(scenario="3m", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[1:] == (640, 3)
