"""The scripted attack-nearest team (envs/combat/scripted.py) and its reference table."""

import numpy as np
import pytest

import envs
from envs.combat import PAPER_SCENARIOS, CombatEnv, core
from envs.combat.scripted import attack_nearest
from eval.scripted_battles import markdown, play


@pytest.mark.parametrize("scenario", [*PAPER_SCENARIOS, "3m"])
def test_every_action_is_available_and_the_dead_no_op(scenario):
    env = envs.make(scenario, num_envs=4, seed=1)  # invalid_action="raise": an unavailable action fails
    _, _, avail = env.reset(seed=1)
    for _ in range(60):
        actions = attack_nearest(env, avail)
        assert np.take_along_axis(avail, actions[..., None], -1).all()
        dead = env.units[:, : env.n_agents, core.HP] <= 0
        assert (actions[dead] == core.NO_OP).all()
        _, _, avail, _, _, _ = env.step(actions)


def test_fighters_attack_the_nearest_enemy_in_range_and_walk_towards_the_rest():
    env = CombatEnv("3m", num_envs=1, seed=0, start_jitter=0.0)
    for slot, (x, y) in enumerate([(10, 10), (10, 20), (30, 30), (14, 10), (12, 10), (20, 28)]):
        env.set_unit(0, slot, x=x, y=y)
    env.set_unit(0, 2, hp=0.0)
    _, _, avail = env.observe()
    actions = attack_nearest(env, avail)[0]
    assert actions[0] == core.N_NON_TARGET_ACTIONS + 1  # enemy 1, 2 away, before enemy 0, 4 away
    assert actions[1] == core.MOVE_EAST  # no enemy within 6: towards their centre (15.3, 16), mostly east
    assert actions[2] == core.NO_OP  # dead


def test_a_medivac_heals_the_most_hurt_ally_in_range():
    env = CombatEnv("MMM", num_envs=1, seed=0, start_jitter=0.0)
    medivac = env.n_agents - 1
    assert env.unit_types[medivac].is_healer
    for slot in range(env.n_units):
        env.set_unit(0, slot, x=40.0 + slot, y=40.0)  # everyone far from the medivac
    env.set_unit(0, medivac, x=5.0, y=5.0)
    env.set_unit(0, 2, x=7.0, y=5.0, hp=30.0)  # a marine at 30 of 45
    env.set_unit(0, 3, x=5.0, y=8.0, hp=15.0)  # a marine at 15 of 45: the one healed
    _, _, avail = env.observe()
    assert attack_nearest(env, avail)[0, medivac] == core.N_NON_TARGET_ACTIONS + 3


def test_fighters_go_for_a_healer_first_but_never_one_they_cannot_hurt():
    env = CombatEnv("MMM", num_envs=1, seed=0, start_jitter=0.0)
    N = env.n_agents
    marauder, marine = 0, 2
    enemy_medivac, enemy_marine = N + 9, N + 2
    assert env.unit_types[enemy_medivac].is_healer and env.unit_types[marauder].name == "marauder"
    for slot in range(env.n_units):
        env.set_unit(0, slot, x=2.0 + 1.5 * (slot % 10), y=30.0 if slot < N else 2.0)  # the armies far apart
    env.set_unit(0, marauder, x=10.0, y=10.0)
    env.set_unit(0, marine, x=10.0, y=14.0)
    env.set_unit(0, enemy_medivac, x=10.0, y=12.0)  # within 6 of both, 2 away
    env.set_unit(0, enemy_marine, x=11.0, y=14.0)  # within 6 of both: 1 from the marine, 4.1 from the marauder
    _, _, avail = env.observe()
    actions = attack_nearest(env, avail)[0]
    first_enemy = core.N_NON_TARGET_ACTIONS
    assert avail[0, marauder, first_enemy + 9]  # attacking the medivac is available, as in SMAC ...
    assert actions[marauder] == first_enemy + 2  # ... but a marauder cannot hit air: the marine
    assert actions[marine] == first_enemy + 9  # a marine shoots the healer before the nearer marine


def test_the_reference_figures_say_what_each_map_asks():
    kite_or_lose = play("3s_vs_4z", episodes=64, seed=0)
    mirrored = play("2s3z", episodes=128, seed=0)
    assert kite_or_lose["win_rate"] == 0.0  # attack-move stalkers never beat the zealots
    assert 0.1 < mirrored["win_rate"] < 0.7  # a mirror match: won sometimes, lost more often
    assert mirrored["enemies_killed"] > 2.0 and mirrored["enemies"] == 5
    text = markdown([kite_or_lose, mirrored], 64)
    assert "| 3s_vs_4z | sc2 | liberty | 0.0% ± 0.0% |" in text and "| 2s3z | sc2 | liberty |" in text
    assert "--clocks" not in text and "--unit-figures" not in text  # the defaults


def test_the_table_plays_each_scenario_under_each_clock_asked_for():
    sc2, smaclite = (play("3m", episodes=64, seed=0, clock=clock) for clock in ("sc2", "smaclite"))
    assert (sc2["clock"], smaclite["clock"]) == ("sc2", "smaclite")
    # Under SMAClite's clock units cover 1.4 times the ground per step: the armies meet, and battles end, sooner.
    assert sc2["episode_length"] > 1.2 * smaclite["episode_length"]
    text = markdown([sc2, smaclite], 64)
    assert "| 3m | sc2 |" in text and "| 3m | smaclite |" in text and "--clocks sc2 smaclite" in text


def test_the_table_plays_each_set_of_unit_figures_asked_for_where_it_matters():
    smac, ladder = (play("6h_vs_8z", episodes=64, seed=0, unit_figures=f) for f in ("liberty", "ladder"))
    assert (smac["unit_figures"], ladder["unit_figures"]) == ("liberty", "ladder")
    # SMAC's hydralisks regenerate: the same battles last longer and they take more zealots with them.
    assert smac["episode_length"] > ladder["episode_length"] and smac["enemies_killed"] > ladder["enemies_killed"]
    same = play("3m", episodes=16, seed=0, unit_figures="ladder")
    assert same["unit_figures"] == "any"  # marines only: the sets change nothing
    text = markdown([smac, ladder, same], 64)
    assert "| 6h_vs_8z | sc2 | ladder |" in text and "| 3m | sc2 | any |" in text
    assert "--unit-figures liberty ladder" in text
    assert "--unit-figures" not in markdown([smac], 64)


def test_a_team_that_only_stops_wins_only_where_idle_agents_fight_back():
    idle = play("6z_vs_24zerg", episodes=64, seed=0, team="stop", auto_acquire=False)
    fights_back = play("6z_vs_24zerg", episodes=64, seed=0, team="stop")  # the default: StarCraft II's rule
    assert idle["return"] == 0.0 and idle["enemies_killed"] == 0.0  # SMAClite's rule: stopped units do nothing
    assert fights_back["win_rate"] > 0.1 and fights_back["enemies_killed"] > 15  # SC2's: the zealots hold and fight
    assert "only stops, idle agents fighting" in markdown([fights_back], 64, team="stop")
    assert "--no-auto-acquire" in markdown([idle], 64, team="stop", auto_acquire=False)
    open_map = markdown([idle], 64, terrain=False)
    assert "on open maps" in open_map and "--no-terrain" in open_map
    assert "on the maps' terrain" in markdown([idle], 64) and "on open maps" not in markdown([idle], 64)
