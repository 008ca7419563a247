"""Sanity of the battles as a whole: focus fire beats random play, and random play never wins.

The simulator is not tuned for scripted policies. Measured with 32 battles each (mean return /
win rate, focus fire against random): 2s3z 11.9 / 3% against 4.2 / 0%, 3s5z 9.5 / 0% against
4.2 / 0%, MMM 12.7 / 22% against 2.6 / 0%, 3s_vs_4z 5.0 / 0% against 3.3 / 0%.
"""

import numpy as np
import pytest

from envs.combat import CombatEnv, core

ATTACK = core.N_NON_TARGET_ACTIONS


def focus_fire(env: CombatEnv, avail: np.ndarray) -> np.ndarray:
    """Every agent attacks the weakest enemy it can (healers heal the most hurt ally);
    an agent with no target in range walks east, towards the enemy."""
    u = env.units
    enemy_left = u[:, env.n_agents:, core.HP] + u[:, env.n_agents:, core.SHIELD]  # [E, n_enemies]
    ally_hurt = u[:, : env.n_agents, core.HP] / env._stats[: env.n_agents, core.HP_MAX]
    actions = np.where(avail[..., core.MOVE_EAST], core.MOVE_EAST, core.STOP)
    actions = np.where(avail[..., core.NO_OP], core.NO_OP, actions)
    for i in range(env.n_agents):
        targets = avail[:, i, ATTACK:]
        healer = env.unit_types[i].is_healer
        key = ally_hurt if healer else enemy_left / 1e4
        key = np.where(targets[:, : key.shape[1]], key, np.inf)
        can = np.isfinite(key).any(1)
        actions[:, i] = np.where(can, ATTACK + key.argmin(1), actions[:, i])
    return actions


def random_valid(rng: np.random.Generator, avail: np.ndarray) -> np.ndarray:
    return (rng.random(avail.shape) * avail).argmax(-1)


def mean_return(scenario: str, policy: str, episodes: int = 32, seed: int = 0) -> tuple[float, float]:
    """Mean return and win rate over the first episodes of ``episodes`` battles run side by side."""
    env = CombatEnv(scenario, num_envs=episodes, seed=seed)
    rng = np.random.default_rng(seed)
    _, _, avail = env.reset(seed=seed)
    returns, active, won = np.zeros(episodes), np.ones(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    while active.any():
        actions = focus_fire(env, avail) if policy == "focus_fire" else random_valid(rng, avail)
        _, _, avail, reward, done, info = env.step(actions)
        returns += np.where(active, reward, 0.0)
        won |= active & info["won"]
        active &= ~done  # battles that finished go on with new episodes, which are not counted
    return float(returns.mean()), float(won.mean())


@pytest.mark.parametrize("scenario", ["2s3z", "3s5z", "MMM"])
def test_focus_fire_deals_clearly_more_damage_than_random_play(scenario):
    scripted, scripted_wins = mean_return(scenario, "focus_fire")
    random, random_wins = mean_return(scenario, "random")
    assert scripted > 1.5 * random and scripted > random + 2.0, (scripted, random)
    assert random_wins == 0.0
