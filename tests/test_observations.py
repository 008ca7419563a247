"""Observations, global state and action masks: SMAC's sizes, features and order."""

import numpy as np
import pytest

from envs.combat import PAPER_SCENARIOS, CombatEnv, core

# (obs, state, n_actions) that SMAC yields with its default flags.
SMAC_SIZES = {
    "2s3z": (80, 120, 11),
    "3s5z": (128, 216, 14),
    "MMM": (160, 290, 16),
    "3s_vs_4z": (42, 61, 10),
    "6h_vs_8z": (78, 140, 14),
    "6z_vs_24zerg": (156, 282, 30),
}


def test_every_paper_scenario_is_covered():
    assert set(SMAC_SIZES) == set(PAPER_SCENARIOS)


@pytest.mark.parametrize("scenario", PAPER_SCENARIOS)
def test_sizes_match_smac(scenario):
    env = CombatEnv(scenario, num_envs=2, seed=0)
    assert (env.obs_dim, env.state_dim, env.n_actions) == SMAC_SIZES[scenario]
    obs, state, avail = env.reset(seed=1)
    assert obs.shape == (2, env.n_agents, env.obs_dim) and obs.dtype == np.float32
    assert state.shape == (2, env.state_dim) and state.dtype == np.float32
    assert avail.shape == (2, env.n_agents, env.n_actions) and avail.dtype == bool
    assert np.all(np.abs(obs) <= 1.0) and np.all(np.abs(state) <= 1.0)


@pytest.mark.parametrize("scenario", ["2s3z", "MMM"])
def test_optional_flags_add_smac_features(scenario):
    base = CombatEnv(scenario, num_envs=1)
    n, a = base.n_agents, base.n_actions
    env = CombatEnv(scenario, num_envs=1, obs_last_action=True, obs_agent_id=True, state_last_action=False)
    assert env.obs_dim == base.obs_dim + (n - 1) * a + n
    assert env.state_dim == base.state_dim - n * a
    obs = env.observe()[0]
    own_id = obs[0, :, -n:]
    assert np.array_equal(own_id, np.eye(n, dtype=np.float32))


def stalker_situation(**kwargs) -> CombatEnv:
    """3s_vs_4z with agent 0 at (10, 10), ally 1 in sight, ally 2 out of sight, one enemy near."""
    env = CombatEnv("3s_vs_4z", num_envs=1, seed=0, start_jitter=0.0, **kwargs)
    for slot, x, y in [(0, 10, 10), (1, 13, 10), (2, 10, 20), (3, 14, 10), (4, 10, 2.5), (5, 25, 25), (6, 26, 25)]:
        env.set_unit(0, slot, x=x, y=y)
    env.set_unit(0, 1, hp=40.0, shield=20.0)
    env.set_unit(0, 3, hp=50.0, shield=25.0)
    env.observe()
    return env


def test_observation_features_and_order():
    env = stalker_situation()
    obs, _, avail = env.observe()
    o = obs[0, 0]
    sight = core.SIGHT_RANGE
    np.testing.assert_allclose(o[:4], [1, 1, 1, 1])  # can move north, south, east, west
    # Enemies: attackable, distance, dx, dy, hp, shield (6 each; one unit type: no type bits).
    np.testing.assert_allclose(o[4:10], [1, 4 / sight, 4 / sight, 0, 0.5, 0.5], rtol=1e-6)
    np.testing.assert_allclose(o[10:16], [0, 7.5 / sight, 0, -7.5 / sight, 1, 1], rtol=1e-6)  # seen, not in range
    assert not o[16:28].any()  # enemies 2, 3 out of sight
    # Allies: visible, distance, dx, dy, hp, shield.
    np.testing.assert_allclose(o[28:34], [1, 3 / sight, 3 / sight, 0, 0.5, 0.25], rtol=1e-6)
    assert not o[34:40].any()  # ally 2, 10 away
    np.testing.assert_allclose(o[40:42], [1, 1])  # own hp, shield
    assert avail[0, 0].tolist() == [False, True, True, True, True, True, True, False, False, False]


def test_last_actions_of_visible_allies_are_observed():
    env = stalker_situation(obs_last_action=True)
    env.step(np.array([[core.STOP, core.MOVE_NORTH, core.STOP]]))
    # Restore the layout (the step moved ally 1) and look again.
    env.set_unit(0, 1, x=13.0, y=10.0)
    obs = env.observe()[0]
    ally_feats = 6 + env.n_actions
    ally_1 = obs[0, 0, 28: 28 + ally_feats]
    assert ally_1[0] == 1.0
    assert np.flatnonzero(ally_1[6:]).tolist() == [core.MOVE_NORTH]
    assert not obs[0, 0, 28 + ally_feats: 28 + 2 * ally_feats].any()  # ally 2 unseen: no action either


def test_state_features_and_order():
    env = stalker_situation()
    env.step(np.array([[core.N_NON_TARGET_ACTIONS, core.STOP, core.MOVE_EAST]]))  # agent 0 fires
    env.set_unit(0, 1, x=13.0, y=10.0)
    env.set_unit(0, 2, x=10.0, y=20.0)
    state = env.observe()[1][0]
    w = h = 32.0
    # Allies: hp, weapon cooldown (fraction), x, y (from the centre, over the map size), shield.
    stalker_cooldown = 1.44  # Liberty's 1.44 game seconds (1.03 Faster s), as the kernels count
    cooldown = env.units[0, 0, core.COOLDOWN] / stalker_cooldown
    assert 0 < cooldown < 1
    agent0 = env.units[0, 0]
    np.testing.assert_allclose(state[0:5], [agent0[core.HP] / 80, cooldown, (agent0[core.X] - 16) / w,
                                            (agent0[core.Y] - 16) / h, agent0[core.SHIELD] / 80], rtol=1e-5)
    ally1_shield = env.units[0, 1, core.SHIELD] / 80  # the zealot next to it has struck
    ally1_cooldown = env.units[0, 1, core.COOLDOWN] / stalker_cooldown  # ... and it struck back (stopped units fight)
    np.testing.assert_allclose(state[5:10], [0.5, ally1_cooldown, (13 - 16) / w, (10 - 16) / h, ally1_shield],
                               rtol=1e-5, atol=1e-7)
    # Enemies: hp, x, y, shield (4 each), starting at 3 * 5.
    zealot = env.units[0, 3]
    np.testing.assert_allclose(state[15:19], [zealot[core.HP] / 100, (zealot[core.X] - 16) / w,
                                              (zealot[core.Y] - 16) / h, zealot[core.SHIELD] / 50], rtol=1e-5)
    # Last actions, one-hot per agent.
    last = state[31:].reshape(3, env.n_actions)
    assert [np.flatnonzero(row).tolist() for row in last] == [[6], [1], [4]]


def test_an_episode_starts_with_no_last_actions_as_in_smac():
    env = CombatEnv("3m", num_envs=2, seed=0, obs_last_action=True)
    obs, state, _ = env.reset(seed=0)
    last_block = state[:, -env.n_agents * env.n_actions:]
    assert not last_block.any()  # SMAC's reset: all zeros, not "no-op"
    _, state, _, _, _, _ = env.step(np.full((2, env.n_agents), core.STOP))
    assert (state[:, -env.n_agents * env.n_actions:].reshape(2, env.n_agents, -1).argmax(-1) == core.STOP).all()


def test_type_bits_follow_smac():
    env = CombatEnv("2s3z", num_envs=1, seed=0)
    # Types in alphabetical order: stalker, zealot. Own features: hp, shield, type.
    own = env.observe()[0][0, :, -2:]
    assert own.tolist() == [[1, 0], [1, 0], [0, 1], [0, 1], [0, 1]]


def test_medivac_state_reports_energy_and_its_mask_heals_allies():
    env = CombatEnv("MMM", num_envs=1, seed=0)
    medivac = [t.name for t in env.unit_types].index("medivac")
    ally_state_feats = 4 + env.n_type_bits
    state = env.observe()[1][0]
    assert state[medivac * ally_state_feats + 1] == pytest.approx(50 / 200)
    avail = env.observe()[2][0, medivac]
    healable = avail[core.N_NON_TARGET_ACTIONS:]
    # As in SMAC: any living non-medivac ally within shooting range, even at full hp.
    u = env.units[0]
    near = np.hypot(u[: env.n_agents, core.X] - u[medivac, core.X], u[: env.n_agents, core.Y] - u[medivac, core.Y])
    expected = (near <= core.SHOOT_RANGE) & (np.arange(env.n_agents) != medivac)
    assert healable[: env.n_agents].tolist() == expected.tolist() and expected.any()
    assert not healable[env.n_agents:].any()
