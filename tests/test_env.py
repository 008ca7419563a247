"""The batched-env contract: seeding, auto-reset, collect-then-reset, drivers, bad input."""

import os
import subprocess
import sys

import numpy as np
import pytest

import envs
from envs.combat import SCENARIOS, CombatEnv, core
from envs.combat import env as combat_env

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def random_actions(rng: np.random.Generator, avail: np.ndarray) -> np.ndarray:
    return (rng.random(avail.shape) * avail).argmax(-1)


def rollout(env: CombatEnv, steps: int, seed: int) -> list[tuple]:
    rng = np.random.default_rng(seed)
    obs, state, avail = env.reset(seed=seed)
    out = [(obs, state, avail)]
    for _ in range(steps):
        obs, state, avail, reward, done, info = env.step(random_actions(rng, avail))
        out.append((obs, state, avail, reward, done, info["won"], info["final_obs"]))
    return out


def assert_same(a: list[tuple], b: list[tuple]) -> None:
    assert len(a) == len(b)
    for row_a, row_b in zip(a, b, strict=True):
        for x, y in zip(row_a, row_b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_same_seed_same_battles_other_seed_other_battles():
    a = rollout(CombatEnv("2s3z", num_envs=4), steps=150, seed=3)
    b = rollout(CombatEnv("2s3z", num_envs=4), steps=150, seed=3)
    assert_same(a, b)
    c = rollout(CombatEnv("2s3z", num_envs=4), steps=5, seed=4)
    assert not np.array_equal(a[0][1], c[0][1])  # start positions differ


def test_start_jitter_makes_battles_differ_and_zero_jitter_does_not():
    jittered = CombatEnv("3s_vs_4z", num_envs=8, seed=0).observe()[1]
    assert len({row.tobytes() for row in jittered}) == 8
    fixed = CombatEnv("3s_vs_4z", num_envs=8, seed=0, start_jitter=0.0).observe()[1]
    assert len({row.tobytes() for row in fixed}) == 1


def test_parallel_and_serial_drivers_agree(monkeypatch):
    n = combat_env.PARALLEL_MIN_ENVS
    parallel = rollout(CombatEnv("MMM", num_envs=n), steps=120, seed=1)
    monkeypatch.setattr(combat_env, "PARALLEL_MIN_ENVS", 10**9)
    serial = rollout(CombatEnv("MMM", num_envs=n), steps=120, seed=1)
    assert_same(parallel, serial)


def test_battles_in_a_batch_are_independent():
    # The same start positions in every battle, different actions: each battle follows its own.
    env = CombatEnv("3m", num_envs=2, seed=0, start_jitter=0.0)
    alone = CombatEnv("3m", num_envs=1, seed=0, start_jitter=0.0)
    rng = np.random.default_rng(0)
    _, _, avail = env.observe()
    for _ in range(30):
        actions = random_actions(rng, avail)
        actions[1] = np.where(avail[1, :, core.NO_OP], core.NO_OP, core.STOP)
        _, state, avail, _, done, _ = env.step(actions)
        _, alone_state, _, _, _, _ = alone.step(actions[:1])
        np.testing.assert_array_equal(state[0], alone_state[0])
        if done.any():
            break


def test_auto_reset_returns_next_episode_and_keeps_the_final_frame():
    env = CombatEnv("3m", num_envs=8, seed=0)
    rng = np.random.default_rng(0)
    obs, state, avail = env.reset(seed=0)
    seen_done, finished = False, 0
    for _ in range(env.episode_limit + 1):
        prev_steps = env.steps.copy()
        obs, state, avail, reward, done, info = env.step(random_actions(rng, avail))
        np.testing.assert_array_equal(info["final_obs"][~done], obs[~done])
        np.testing.assert_array_equal(info["episode_length"], prev_steps + 1)
        finished += int(done.sum())
        if done.any():
            seen_done = True
            assert (env.steps[done] == 0).all()  # the next episode has begun
            fresh = state[done]
            # A fresh battle: everybody alive at full health.
            hp_cols = [u * (4 + env.ally_shield_bits + env.n_type_bits) for u in range(env.n_agents)]
            assert np.all(fresh[:, hp_cols] == 1.0)
            assert avail[done][:, :, core.STOP].all()
            assert not np.array_equal(info["final_state"][done], fresh)
    assert seen_done
    assert env.reset_count == 2 * 8 + finished  # per battle: the constructor, reset(), then each end


def test_truncation_is_told_apart_from_termination():
    env = CombatEnv("3s_vs_4z", num_envs=4, seed=0, episode_limit=2)
    stop = np.full((4, 3), core.STOP)
    _, _, _, _, done, info = env.step(stop)
    assert not done.any()
    _, _, _, _, done, info = env.step(stop)
    assert done.all() and info["truncated"].all() and not info["terminated"].any() and not info["won"].any()


def test_collect_then_reset_mode():
    env = CombatEnv("3s_vs_4z", num_envs=2, seed=0, episode_limit=2, autoreset=False)
    stop = np.full((2, 3), core.STOP)
    env.step(stop)
    obs, state, avail, _, done, info = env.step(stop)
    assert done.all()
    np.testing.assert_array_equal(obs, info["final_obs"])  # the last frame stays
    with pytest.raises(ValueError, match=r"call reset\(\)"):
        env.step(stop)
    env.reset()
    _, _, _, _, done, _ = env.step(stop)
    assert not done.any()


def test_make_and_names():
    assert set(SCENARIOS) <= set(envs.names())
    env = envs.make("corridor", num_envs=3, seed=0)
    assert env.scenario.name == "6z_vs_24zerg" and env.num_envs == 3
    for attr in ("num_envs", "n_agents", "n_actions", "obs_dim", "state_dim", "episode_limit"):
        assert isinstance(getattr(env, attr), int)
    assert env.episode_limit == 200


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown scenario '4s_vs_4z'; known scenarios: .*3s_vs_4z.*corridor"):
        CombatEnv("4s_vs_4z")
    with pytest.raises(ValueError, match="known"):
        envs.make("no_such_env")


@pytest.mark.parametrize("name, option, known", [
    ("3m", "auto_aquire", "auto_acquire"), ("signal", "n_agent", "n_agents"), ("navigation", "agents", "n_agents"),
    ("predator_prey", "teams", "opponent")])
def test_a_misspelt_env_option_is_a_clear_error_that_lists_the_options(name, option, known):
    # (--env-kwargs reaches make: a typo must not be a TypeError from deep inside)
    with pytest.raises(ValueError, match=rf"unknown option '{option}' for env '{name}'; its options: .*{known}"):
        envs.make(name, num_envs=1, seed=0, **{option: 1})


@pytest.mark.parametrize("kwargs, message", [
    ({"num_envs": 0}, "num_envs must be a positive integer"),
    ({"episode_limit": 0}, "episode_limit must be a positive integer"),
    ({"invalid_action": "ignore"}, r"invalid_action must be one of \('raise', 'stop'\)"),
    ({"render_mode": "human"}, "render_mode must be None or one of"),
    ({"start_jitter": -1.0}, "start_jitter must be >= 0"),
])
def test_bad_options_are_refused_clearly(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CombatEnv("3m", **kwargs)


def test_bad_actions_are_refused_clearly():
    env = CombatEnv("3m", num_envs=2, seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(num_envs, n_agents\) = \(2, 3\), got \(3,\)"):
        env.step(np.ones(3, dtype=int))
    with pytest.raises(ValueError, match="actions must be integers, got dtype float64"):
        env.step(np.ones((2, 3)))
    with pytest.raises(ValueError, match=r"env 1, agent 2: action 9 is out of range; actions are 0..8"):
        env.step(np.array([[1, 1, 1], [1, 1, 9]]))
    with pytest.raises(ValueError, match=r"env 0, agent 0: action 0 \(no-op\) is not available"):
        env.step(np.array([[0, 1, 1], [1, 1, 1]]))
    before = env.units.copy()
    with pytest.raises(ValueError):
        env.step(np.array([[0, 1, 1], [1, 1, 1]]))
    np.testing.assert_array_equal(env.units, before)  # a refused step changes nothing


def test_unknown_unit_figure_is_refused():
    env = CombatEnv("3m", num_envs=1)
    with pytest.raises(ValueError, match="unknown unit figure 'armour'; known: x, y, hp"):
        env.set_unit(0, 0, armour=3)


def test_omp_num_threads_holds_for_torch_after_many_battles_step():
    # numba's omp layer sets the thread count that torch reads at every parallel call; with
    # OMP_NUM_THREADS=1, two runs on two cores must stay at one thread each (run in a fresh
    # process: the count is read when envs.combat is imported).
    script = ("import numpy as np, torch, envs; env = envs.make('3m', num_envs=64, seed=0); "
              "_, _, avail = env.reset(); env.step(np.where(avail[..., 1], 1, 0)); print(torch.get_num_threads())")
    environment = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    environment.update(OMP_NUM_THREADS="1", PYTHONPATH=REPO + os.pathsep + environment.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
