"""The env's clock, figures worked out by hand from the game's data.

StarCraft II runs 16 game loops per game second, and Faster speed (Liquipedia's figures) 1.4 game
seconds per real second: 22.4 loops. An agent step is 8 loops: 8 / 22.4 = 0.357 s of Faster time
under the "sc2" clock, and 8 / 16 = 0.5 s under "smaclite", which runs Liquipedia's Faster figures
per game second. Shields, heals and energy come from the game's own data per game second and are
the same per step under both.
"""

import pytest

import envs
from envs.combat import CombatEnv, core
from envs.combat.clock import CLOCKS
from tests.test_mechanics import FAR, act, battle, figures, touching

CLOCK_NAMES = list(CLOCKS)


def test_the_clock_is_an_option_with_the_sc2_default_and_a_clear_error():
    assert CombatEnv("3m").clock.name == "sc2"
    smaclite = envs.make("3m", clock="smaclite")  # how vbc.py's --env-kwargs '{"clock": "smaclite"}' reaches it
    assert smaclite.clock.name == "smaclite"
    assert envs.default_options("3m")["clock"] == "sc2"
    with pytest.raises(ValueError, match=r"clock must be one of 'sc2', 'smaclite', got 'faster'"):
        CombatEnv("3m", clock="faster")
    # A step is 0.357 s of Faster time (2.8 frames per real second) under StarCraft II's clock, 0.5 s under SMAClite's.
    assert CombatEnv("3m").metadata["render_fps"] == pytest.approx(2.8)
    assert smaclite.metadata["render_fps"] == 2.0


def test_the_smaclite_clock_puts_smaclites_own_figures_into_the_kernels():
    # The kernels are those SMAClite's figures ran in before the clock existed, so these figures
    # (SMAClite's unit files and constants) are what keeps its runs' battles exactly as they were;
    # checked once against trajectories recorded before the change.
    env = CombatEnv("MMM", clock="smaclite")
    by_name = {t.name: u for u, t in enumerate(env.unit_types)}
    stats = env._stats
    assert stats[by_name["marine"], core.SPEED] == 3.15 and stats[by_name["marine"], core.COOLDOWN_MAX] == 0.61
    assert stats[by_name["marauder"], core.COOLDOWN_MAX] == 1.07
    medivac = by_name["medivac"]
    assert stats[medivac, core.HEAL_RATE] == 9.0 and stats[medivac, core.ENERGY_REGEN] == 0.5625
    protoss = CombatEnv("2s3z", clock="smaclite", unit_figures="ladder")._stats  # those runs' figures
    assert protoss[0, core.SPEED] == 4.13 and protoss[0, core.COOLDOWN_MAX] == 1.34  # stalker
    assert protoss[2, core.SPEED] == 3.15 and protoss[2, core.COOLDOWN_MAX] == 0.86  # zealot
    assert CombatEnv("6z_vs_24zerg", clock="smaclite")._stats[6, core.HP_REGEN] == 0.38  # zergling
    assert (core.SHIELD_DELAY, core.SHIELD_REGEN) == (10.0, 2.0)
    # StarCraft II's: figures in game seconds, e.g. SMAC's stalker's 4.13 / 1.4 = 2.95 per game second
    # and 1.44 game seconds between shots (23 loops), Liberty's own figure.
    sc2 = CombatEnv("2s3z")._stats
    assert sc2[0, core.SPEED] == pytest.approx(2.95) and sc2[0, core.COOLDOWN_MAX] == pytest.approx(1.44)


@pytest.mark.parametrize("clock, stalker, zealot", [
    # 4.13 and 3.15 per Faster second for 8 / 22.4 s: 1.475 and 1.125 (2.95 and 2.25 per game
    # second for half of one: 2.25 is Liquipedia's Normal-speed zealot figure).
    ("sc2", 1.475, 1.125),
    # For 0.5 s: 2.065, more than the move's 2 units, so the stalker stops at 2; 1.575.
    ("smaclite", 2.0, 1.575)])
def test_how_far_a_stalker_and_a_zealot_move_in_one_step(clock, stalker, zealot):
    for slot, expected in ((0, stalker), (2, zealot)):  # 2s3z: agents 0-1 stalkers, 2-4 zealots
        env = battle("2s3z", keep=[slot, 5], clock=clock)
        env.set_unit(0, slot, x=4.0, y=4.0)
        env.set_unit(0, 5, x=FAR[0], y=FAR[1])
        env.observe()
        act(env, **{f"a{slot}": core.MOVE_EAST})
        assert figures(env, slot)["x"] - 4.0 == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("scenario, attacker, options, per_hit, hits", [
    # 10 steps are 80 loops (0-79). A zealot attacks (two hits of 8) every 0.86 Faster seconds:
    # sc2, 0.86 * 22.4 = 19.264 loops: attacks on loops 0, 20, 39, 58 and 78 (the first loops at or
    # past k * 19.264): 5 attacks, 10 hits;
    ("2s3z", "zealot", {"clock": "sc2"}, 8.0, 10),
    # smaclite, 0.86 * 16 = 13.76 loops: loops 0, 14, 28, 42, 56 and 69: 6 attacks, 12 hits.
    ("2s3z", "zealot", {"clock": "smaclite"}, 8.0, 12),
    # SMAC's (Liberty's) stalker shoots 10 every 1.44 game s, 23.04 loops: loops 0, 24, 47 and 70 (its
    # +4 is against armored units, not zealots); the ladder's 13 every 1.34 s, 30.016 loops: 0, 31, 61.
    ("3s_vs_4z", "stalker", {}, 10.0, 4),
    ("3s_vs_4z", "stalker", {"unit_figures": "ladder"}, 13.0, 3)])
def test_an_attackers_hits_in_ten_steps(scenario, attacker, options, per_hit, hits):
    # The first agent of the attacker's type attacks the first enemy, whose shield is so big that it
    # takes every hit whole (shields have no armor); the attacker survives what it takes back.
    probe = CombatEnv(scenario)
    agent = [t.name for t in probe.unit_types].index(attacker)
    target = probe.n_agents
    env = battle(scenario, keep=[agent, target], **options)
    env.set_unit(0, agent, x=4.0, y=4.0)
    env.set_unit(0, target, x=4.0 + touching(attacker, probe.unit_types[target].name), y=4.0, shield=10_000.0)
    env.observe()
    for _ in range(10):
        act(env, **{f"a{agent}": core.N_NON_TARGET_ACTIONS + 0})
    assert figures(env, agent)["hp"] > 0
    assert 10_000.0 - figures(env, target)["shield"] == per_hit * hits


@pytest.mark.parametrize("clock", CLOCK_NAMES)
def test_shields_come_back_after_twenty_steps_at_one_point_a_step(clock):
    # The game's 10 game seconds without damage, then 2 per game second: at Faster speed 7.14 s and
    # 2.8/s, which sc2's 0.357 s steps make 20 steps and 1.0 a step; smaclite runs 10 s and 2/s in
    # 0.5 s steps: the same 20 steps and 1.0 a step (while its units move and fire 1.4 times as much).
    env = battle("3s_vs_3z", keep=[0, 3], clock=clock)  # stalkers against zealots
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 3, x=4.0 + touching("zealot", "stalker"), y=4.0)
    env.observe()
    act(env)  # step 1: the zealot's two hits on its first loop take the shield from 80 to 64
    shields = [figures(env, 0)["shield"]]
    for _ in range(22):  # steps 2-23, the zealot kept away
        env.set_unit(0, 3, x=FAR[0], y=FAR[1])
        act(env)
        shields.append(figures(env, 0)["shield"])
    # 160 loops of waiting from the hit's loop: loops 0-159, steps 1-20; regeneration from step 21.
    assert shields[:20] == [64.0] * 20
    assert shields[20:] == [65.0, 66.0, 67.0]


@pytest.mark.parametrize("clock", CLOCK_NAMES)
def test_a_medivacs_heal_and_energy_per_step(clock):
    # The game's 9 hp per game second at 3 hp per energy, energy back at 0.5625 per game second;
    # per Faster second 12.6 and 0.7875, times 8 / 22.4 s under sc2: per step 4.5 hp for 1.5 energy
    # and 0.28125 energy back. smaclite takes 9 and 0.5625 per 0.5 s step: the same.
    probe = CombatEnv("MMM", num_envs=1)
    names = [t.name for t in probe.unit_types[: probe.n_agents]]
    medivac, patient = names.index("medivac"), names.index("marine")
    env = battle("MMM", keep=[medivac, patient, probe.n_agents], clock=clock)
    env.set_unit(0, medivac, x=4.0, y=4.0)
    env.set_unit(0, patient, x=6.0, y=4.0, hp=20.0)
    env.set_unit(0, probe.n_agents, x=FAR[0], y=FAR[1])  # an enemy far away: the battle goes on
    env.observe()
    energy = figures(env, medivac)["energy"]
    assert energy == 50.0
    act(env, **{f"a{medivac}": core.N_NON_TARGET_ACTIONS + patient})
    assert figures(env, patient)["hp"] == 24.5
    assert figures(env, medivac)["energy"] == 50.0 - 1.5 + 0.28125


@pytest.mark.parametrize("unit_figures, overrides, speed", [
    # MMM: agent 9 is the medivac. SMAC's, Liberty's, flies 2.75 a game second (3.85 at Faster): 8 / 22.4 s
    # of it a step. The ladder's flies 3.5, but as SMAClite's healers it keeps pace with its team's
    # slowest living fighter while it moves: the one marine left, at 3.15, unless that one is faster.
    ("smac", None, 3.85), ("ladder", None, 3.15), ("ladder", {"marine": {"speed": 10.0}}, 3.5)])
def test_how_far_a_medivac_flies_in_one_step(unit_figures, overrides, speed):
    env = battle("MMM", keep=[2, 9, 10], unit_figures=unit_figures, unit_overrides=overrides)
    assert env.unit_types[9].name == "medivac" and env.unit_types[2].name == "marine"
    env.set_unit(0, 2, x=FAR[0], y=4.0)
    env.set_unit(0, 9, x=4.0, y=4.0)
    env.set_unit(0, 10, x=FAR[0], y=FAR[1])
    env.observe()
    act(env, a9=core.MOVE_EAST)
    assert figures(env, 9)["x"] - 4.0 == pytest.approx(speed * 8 / 22.4, rel=1e-12)


@pytest.mark.parametrize("unit_figures, regenerated", [("ladder", 0.0), ("smac", 0.38 * 8 / 22.4)])
def test_a_hydralisk_regenerates_only_as_smacs_does(unit_figures, regenerated):
    # SMAC's Hydralisk_RL regains the game's 0.2734 hp per game second, 0.38 per Faster second.
    env = battle("6h_vs_8z", keep=[0, 6], unit_figures=unit_figures)
    env.set_unit(0, 0, x=4.0, y=4.0, hp=50.0)
    env.set_unit(0, 6, x=FAR[0], y=FAR[1])
    env.observe()
    act(env)
    assert figures(env, 0)["hp"] == pytest.approx(50.0 + regenerated, rel=1e-12)


@pytest.mark.parametrize("clock, regenerated", [
    ("sc2", 0.38 * 8 / 22.4),  # 0.38 hp per Faster second (Liquipedia; the game's 0.27 per game second)
    ("smaclite", 0.38 * 0.5)])
def test_zergling_regeneration_per_step(clock, regenerated):
    env = battle("6z_vs_24zerg", keep=[0, 6], clock=clock)  # zealots against zerglings
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 6, x=FAR[0], y=FAR[1], hp=10.0)
    env.observe()
    act(env)
    assert figures(env, 6)["hp"] == pytest.approx(10.0 + regenerated, rel=1e-12)


@pytest.mark.parametrize("clock, feature", [
    # A stalker that fired on the step's first loop has 8 loops of its cooldown behind it: sc2,
    # 1 - 8 / 23.04 (1.44 game s, 16 loops each); smaclite, 1 - 8 / 16.457 (1.44 / 1.4 Faster s at 16).
    # SMAC's state divides the game's weapon cooldown in loops by 35 for a stalker: (23 - 8) / 35 = 0.43.
    ("sc2", 1 - 8 / 23.04),
    ("smaclite", 1 - 8 / (1.44 / 1.4 * 16))])
def test_the_states_cooldown_feature_is_the_part_of_the_cooldown_left(clock, feature):
    env = battle("3s_vs_4z", keep=[0, 3], clock=clock)
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 3, x=9.0, y=4.0)  # in range, out of the zealot's reach for a step
    env.observe()
    _, state, _, _, _, _ = act(env, a0=core.N_NON_TARGET_ACTIONS + 0)
    assert figures(env, 3)["shield"] == 50.0 - 10.0  # it fired
    assert state[0, 1] == pytest.approx(feature, rel=1e-6)  # (float32)
