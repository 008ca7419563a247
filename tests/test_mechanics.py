"""Battle mechanics, checked on hand-built situations.

Each test builds a one-battle env, removes the units it does not need (hp 0), puts the rest
where it wants them with ``set_unit`` and steps. One agent step is 8 game loops, half a game
second, which under the default clock (StarCraft II's) is 0.357 s of the Faster-speed unit figures;
tests/test_clock.py checks the clocks by hand. Agents act only on orders here (auto_acquire off,
SMAClite's rule) so that each test sees one mechanic; the tests of auto_acquire turn StarCraft II's
rule, the default, back on.
"""

import numpy as np
import pytest

from envs.combat import CombatEnv, core
from envs.combat.units import UNIT_TYPES, get_unit_type

GAME_SECONDS = core.TICK * core.TICKS_PER_STEP  # game seconds per agent step, under either clock
STOP, NO_OP, MOVE_EAST = core.STOP, core.NO_OP, core.MOVE_EAST
FAR = (30.0, 30.0)  # a corner far from the action at (4, 4)


def battle(scenario: str, keep: list[int], auto_acquire: bool = False, terrain: bool = False,
           **kwargs) -> CombatEnv:
    """A one-battle env in which only the unit slots in ``keep`` are alive. On an open map unless
    asked: these tests place units by hand where a map's cliffs may be."""
    env = CombatEnv(scenario, num_envs=1, seed=0, start_jitter=0.0, auto_acquire=auto_acquire, terrain=terrain,
                    **kwargs)
    for u in range(env.n_units):
        if u not in keep:
            env.set_unit(0, u, hp=0.0, shield=0.0)
    env.observe()
    return env


def act(env: CombatEnv, **agent_actions: int) -> tuple:
    """Step with the given actions (``a0=6``...); living agents not named stop, dead ones no-op."""
    actions = np.where(env.units[0, : env.n_agents, core.HP] > 0, STOP, NO_OP)[None]
    for name, action in agent_actions.items():
        actions[0, int(name[1:])] = action
    return env.step(actions)


def figures(env: CombatEnv, unit: int) -> dict[str, float]:
    u = env.units[0, unit]
    return {"x": u[core.X], "y": u[core.Y], "hp": u[core.HP], "shield": u[core.SHIELD],
            "energy": u[core.ENERGY], "cooldown": u[core.COOLDOWN]}


def touching(a: str, b: str) -> float:
    """A centre distance at which melee unit ``a`` reaches unit ``b``."""
    return UNIT_TYPES[a].radius + UNIT_TYPES[b].radius + 0.05


# --------------------------------------------------------------------------- damage

def test_zealot_hit_goes_to_shield_first_then_hp_minus_armor():
    # 3s_vs_3z: agents 0-2 are stalkers, enemies 3-5 zealots.
    env = battle("3s_vs_3z", keep=[0, 3])
    env.set_unit(0, 0, x=4.0, y=4.0, shield=5.0)
    env.set_unit(0, 3, x=4.0 + touching("zealot", "stalker"), y=4.0)
    env.observe()
    _, _, _, reward, done, _ = act(env)
    # The zealot strikes twice for 8: the first hit takes the last 5 shield and 3 - 1 armor = 2
    # hp; the second, on no shield, 8 - 1 = 7 hp. Its cooldown (0.86 s) allows one attack.
    stalker = figures(env, 0)
    assert stalker["shield"] == 0.0
    assert stalker["hp"] == pytest.approx(80 - 2 - 7)
    assert reward[0] == 0.0  # damage taken by allies is not rewarded
    assert not done[0]


@pytest.mark.parametrize("overrides, hp", [(None, 80), ({"hydralisk": {"hp": 90}}, 90)])
def test_zealots_kill_a_hydralisk_of_80_or_90_hp_in_its_number_of_attacks(overrides, hp):
    # 6h_vs_8z: agents 0-5 are hydralisks (SMAC's 80 hp, the ladder's 90; no armor), enemies 6-13
    # zealots, 2 hits of 8 an attack: 80 hp falls in 5 attacks, 90 in 6 (the last 10). The ladder's
    # figures: hydralisks that do not regenerate between the attacks (tests/test_clock.py has that).
    env = battle("6h_vs_8z", keep=[0, 1, 6], unit_figures="ladder", unit_overrides=overrides)
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 1, x=FAR[0], y=FAR[1])  # alive, so that the battle goes on after hydralisk 0 dies
    env.set_unit(0, 6, x=4.0 + touching("zealot", "hydralisk"), y=4.0)
    env.observe()
    assert figures(env, 0)["hp"] == hp
    seen = [hp]
    for _ in range(30):  # 10.7 s: time for 12 attacks
        act(env)  # the hydralisks stand; the zealot attacks every 0.86 s
        seen.append(figures(env, 0)["hp"])
    assert sorted(set(seen), reverse=True) == [max(hp - 16 * k, 0) for k in range(-(-hp // 16) + 1)]


def test_unit_overrides_change_a_type_for_one_battle_and_name_what_they_may_change():
    # The ladder's stalker: 13 (+5 armored) every 1.34 s, where SMAC's has 10 (+4) every 1.03 s.
    ladder = {"stalker": {"damage": 13, "bonus": {"armored": 5}, "cooldown": 1.34}}
    env = CombatEnv("2s3z", unit_overrides=ladder)
    stalker, enemy_stalker = env.unit_types[0], env.unit_types[env.n_agents]
    assert (stalker.damage, stalker.bonus, stalker.cooldown) == (13, {"armored": 5}, 1.34)
    assert enemy_stalker == stalker  # by type: the enemies' stalkers too
    assert env._damage[0, env.n_agents] == 18.0  # a stalker hits a stalker (armored) for 13 + 5
    assert CombatEnv("2s3z").unit_types[0].damage == 10  # the defaults stay
    for overrides, problem in [({"hydra": {"hp": 80}}, "unknown unit type 'hydra'; known unit types: stalker"),
                               ({"stalker": {"life": 80}}, "unknown figure 'life'; figures: hp, armor"),
                               ({"stalker": {"hp": "80"}}, r"\['hp'\] must be a number >= 0"),
                               ({"stalker": {"bonus": {"heavy": 4}}}, "must map attributes .light, armored"),
                               ({"stalker": 80}, "must map figures to values")]:
        with pytest.raises(ValueError, match=problem):
            CombatEnv("2s3z", unit_overrides=overrides)


def test_armor_never_reduces_a_hit_below_half_a_point():
    env = battle("3s_vs_3z", keep=[0, 3])
    assert env._damage[3, 0] == 8.0  # the zealot's 8 per hit ...
    env._damage[3, 0] = 1.0  # ... made 1, against the stalker's 1 armor
    env.set_unit(0, 0, x=4.0, y=4.0, shield=0.0)
    env.set_unit(0, 3, x=4.0 + touching("zealot", "stalker"), y=4.0)
    env.observe()
    act(env)
    assert figures(env, 0)["hp"] == pytest.approx(80 - 2 * core.MIN_DAMAGE)


def test_stalker_deals_bonus_damage_to_armored_targets_and_is_rewarded():
    # 3s_vs_4z: stalkers against zealots (light): 10 per shot; a stalker (armored) takes 14.
    assert UNIT_TYPES["stalker"].damage_per_hit(UNIT_TYPES["zealot"]) == 10
    assert UNIT_TYPES["stalker"].damage_per_hit(UNIT_TYPES["stalker"]) == 14
    env = battle("3s_vs_4z", keep=[0, 3])
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 3, x=9.0, y=4.0)  # in shooting range, out of the zealot's reach for a step
    env.observe()
    _, _, _, reward, _, _ = act(env, a0=core.N_NON_TARGET_ACTIONS + 0)
    zealot = figures(env, 3)
    assert zealot["shield"] == 50 - 10 and zealot["hp"] == 100
    assert reward[0] == pytest.approx(10 * env.reward_scale)


def test_shields_regenerate_only_after_ten_seconds_without_damage():
    env = battle("3s_vs_3z", keep=[0, 3])
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 3, x=4.0 + touching("zealot", "stalker"), y=4.0)
    env.observe()
    act(env)  # the zealot strikes on the first tick of this step: shield 80 -> 64
    hit_shield = figures(env, 0)["shield"]
    assert hit_shield == 64.0
    ticks_until_regen = round(core.SHIELD_DELAY / core.TICK)  # counted from the tick of the hit
    steps_waiting = ticks_until_regen // core.TICKS_PER_STEP
    history = []
    for _ in range(steps_waiting + 10):
        env.set_unit(0, 3, x=FAR[0], y=FAR[1])  # keep the zealot away
        act(env)
        history.append(figures(env, 0)["shield"])
    # Waiting: steps 2..20 (the hit's tick plus 159 more make 10 s at the end of step 20).
    assert history[: steps_waiting - 1] == [hit_shield] * (steps_waiting - 1)
    # Then 2 shield points per second, 1 per step, up to the maximum.
    assert history[steps_waiting - 1] == pytest.approx(hit_shield + core.SHIELD_REGEN * GAME_SECONDS)
    assert np.all(np.diff(history[steps_waiting - 2:]) == pytest.approx(core.SHIELD_REGEN * GAME_SECONDS))


def test_weapon_cooldown_limits_the_rate_of_fire():
    env = battle("3s_vs_4z", keep=[0, 3])
    env.set_unit(0, 0, x=4.0, y=4.0)
    shots, seconds = 0, 20.0  # of Faster time: 56 steps
    for _ in range(round(seconds / env.clock.step_seconds)):
        # A fresh zealot 6 away every step: in range for the stalker, never able to strike.
        env.set_unit(0, 3, x=10.0, y=4.0, hp=100.0, shield=50.0)
        env.observe()
        act(env, a0=core.N_NON_TARGET_ACTIONS + 0)
        lost = 150.0 - figures(env, 3)["hp"] - figures(env, 3)["shield"]
        assert lost in (0.0, 10.0)  # never two shots within one 0.357 s step (cooldown 1.03 s)
        shots += lost > 0
    # Shots at 0, 1.03, 2.06, ... s: 20 of them start within 20 s.
    assert shots == int(np.floor(seconds / UNIT_TYPES["stalker"].cooldown)) + 1


def test_melee_units_close_in_before_striking():
    # 2s3z: agents 0-1 stalkers, 2-4 zealots; enemies 5-6 stalkers, 7-9 zealots.
    env = battle("2s3z", keep=[2, 7])
    env.set_unit(0, 2, x=4.0, y=4.0)
    env.set_unit(0, 7, x=9.0, y=4.0)
    env.observe()
    attack = core.N_NON_TARGET_ACTIONS + 2  # enemy 2 is slot 7
    assert env.observe()[2][0, 2, attack]
    act(env, a2=attack)
    # 5 apart, 3.15 units per Faster second: a step (1.125) is not enough to reach, so no damage yet.
    enemy = figures(env, 7)
    assert enemy["shield"] == 50.0
    assert figures(env, 2)["x"] > 4.0 + 1.0
    for _ in range(3):
        act(env, a2=attack)
    assert figures(env, 7)["shield"] < 50.0


# --------------------------------------------------------------------------- healing, regeneration

def mmm_slots(env: CombatEnv) -> tuple[int, list[int]]:
    names = [t.name for t in env.unit_types[: env.n_agents]]
    return names.index("medivac"), [i for i, n in enumerate(names) if n == "marine"]


def test_medivac_restores_hp_and_spends_energy():
    env = CombatEnv("MMM", num_envs=1, seed=0, start_jitter=0.0, auto_acquire=False)
    medivac, marines = mmm_slots(env)
    patient = marines[0]
    enemy = env.n_agents  # keep one enemy fighter, far away, so the battle goes on
    env = battle("MMM", keep=[medivac, patient, enemy])
    env.set_unit(0, medivac, x=4.0, y=4.0)
    env.set_unit(0, patient, x=6.0, y=4.0, hp=20.0)
    env.set_unit(0, enemy, x=FAR[0], y=FAR[1])
    avail = env.observe()[2]
    heal = core.N_NON_TARGET_ACTIONS + patient
    assert avail[0, medivac, heal]
    assert not avail[0, medivac, core.N_NON_TARGET_ACTIONS + medivac]  # not itself
    energy0 = figures(env, medivac)["energy"]
    act(env, **{f"a{medivac}": heal})
    medivac_type = UNIT_TYPES["medivac"]
    healed = env.clock.data_rate(medivac_type.heal_rate) * GAME_SECONDS  # 9 hp per game second
    assert figures(env, patient)["hp"] == pytest.approx(20.0 + healed)
    spent = healed / medivac_type.heal_per_energy  # 3 energy per game second of healing
    regen = env.clock.data_rate(medivac_type.energy_regen) * GAME_SECONDS
    assert figures(env, medivac)["energy"] == pytest.approx(energy0 - spent + regen)


def test_medivac_without_energy_cannot_heal_and_cannot_attack():
    env0 = CombatEnv("MMM", num_envs=1)
    medivac, marines = mmm_slots(env0)
    env = battle("MMM", keep=[medivac, marines[0], env0.n_agents])
    env.set_unit(0, medivac, x=4.0, y=4.0, energy=0.0)
    env.set_unit(0, marines[0], x=5.0, y=4.0, hp=20.0)
    env.set_unit(0, env.n_agents, x=7.0, y=4.0)  # an enemy marauder in range
    env.observe()
    assert env._damage[medivac].max() == 0.0
    act(env, **{f"a{medivac}": core.N_NON_TARGET_ACTIONS + marines[0]})
    # Only the energy regenerated during the step (0.28) is spent, at 3 hp per energy.
    medivac_type = UNIT_TYPES["medivac"]
    regen_hp = env.clock.data_rate(medivac_type.energy_regen) * GAME_SECONDS * medivac_type.heal_per_energy
    assert figures(env, marines[0])["hp"] < 20.0 + regen_hp + 1e-9


def test_zerglings_regenerate_hp():
    # 6z_vs_24zerg: 6 zealots against 24 zerglings.
    env = battle("6z_vs_24zerg", keep=[0, 6])
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 6, x=FAR[0], y=FAR[1], hp=10.0)
    env.observe()
    act(env)
    assert figures(env, 6)["hp"] == pytest.approx(10.0 + 0.38 * env.clock.step_seconds)


# --------------------------------------------------------------------------- movement

@pytest.mark.parametrize("scenario, slot, unit", [("2s3z", 0, "stalker"), ("2s3z", 2, "zealot")])
def test_a_move_goes_two_units_at_the_units_speed(scenario, slot, unit):
    enemy = 5
    env = battle(scenario, keep=[slot, enemy])
    env.set_unit(0, slot, x=4.0, y=4.0)
    env.set_unit(0, enemy, x=FAR[0], y=FAR[1])
    env.observe()
    act(env, **{f"a{slot}": MOVE_EAST})
    moved = figures(env, slot)["x"] - 4.0
    assert moved == pytest.approx(min(core.MOVE_AMOUNT, UNIT_TYPES[unit].speed * env.clock.step_seconds))
    assert figures(env, slot)["y"] == 4.0


def test_ground_units_do_not_stack_but_air_units_fly_over():
    env0 = CombatEnv("MMM", num_envs=1)
    medivac, marines = mmm_slots(env0)
    env = battle("MMM", keep=[medivac, marines[0], marines[1], env0.n_agents])
    for u in (medivac, marines[0], marines[1]):
        env.set_unit(0, u, x=8.0, y=8.0)
    env.set_unit(0, env.n_agents, x=FAR[0], y=FAR[1])
    env.observe()
    act(env)
    a, b, m = figures(env, marines[0]), figures(env, marines[1]), figures(env, medivac)
    gap = np.hypot(a["x"] - b["x"], a["y"] - b["y"])
    assert gap >= 2 * UNIT_TYPES["marine"].radius - 1e-9
    assert (m["x"], m["y"]) == (8.0, 8.0)  # the medivac was not pushed


def test_units_stay_inside_the_map():
    env = battle("3s_vs_3z", keep=[0, 3])
    env.set_unit(0, 0, x=0.7, y=16.0)
    env.set_unit(0, 3, x=FAR[0], y=FAR[1])
    avail = env.observe()[2]
    assert not avail[0, 0, core.MOVE_WEST]  # half a move west leaves the map
    assert avail[0, 0, core.MOVE_EAST]
    env.set_unit(0, 0, x=1.5)
    env.observe()
    act(env, a0=core.MOVE_WEST)
    assert figures(env, 0)["x"] == pytest.approx(UNIT_TYPES["stalker"].radius)


# --------------------------------------------------------------------------- terrain

def test_simple_and_corridor_terrain_cells():
    band = CombatEnv("2s3z", num_envs=1).pathable  # [y, x]; terrain is on by default
    assert band.shape == (32, 32) and band[8:24].all() and not band[:8].any() and not band[24:].any()
    assert CombatEnv("2s3z", num_envs=1, terrain=False).pathable.all()  # terrain off: an open map
    corridor = CombatEnv("6z_vs_24zerg", num_envs=1, terrain=True).pathable
    # The neck: rows y = 12 and 13 share only the cells x = 11..14.
    assert np.flatnonzero(corridor[12] & corridor[13]).tolist() == [11, 12, 13, 14]
    for x, y in ((19.04, 19.12), (27.91, 28.24), (4.47, 4.33)):  # both starts and the attack point
        assert corridor[int(y), int(x)]
    assert CombatEnv("3s_vs_4z", num_envs=1, terrain=True).pathable.all()  # open in SMAC's map file too


def test_6h_vs_8z_is_smacs_walled_arena_and_its_open_layout_the_first_map():
    # SMAC's map file: 152 cells, rows 8-9 and 18-19 at x 10-19, rows 10-17 at x 8-21; the hydralisks
    # start at (14.60, 9.49), the zealots at (14.41, 16.76), and attack-move to the hydralisks' point.
    env = CombatEnv("6h_vs_8z", num_envs=64, seed=0)
    arena = env.pathable
    assert arena.sum() == 152 and arena[8, 10:20].all() and arena[19, 10:20].all() and arena[10:18, 8:22].all()
    assert not (arena[8, 9] or arena[8, 20] or arena[10, 7] or arena[10, 22] or arena[7].any() or arena[20].any())
    assert env.scenario.attack_point == (14.60, 9.49)
    hydralisks, zealots = env.units[:, :6, [core.X, core.Y]], env.units[:, 6:, [core.X, core.Y]]
    assert np.abs(hydralisks.mean(axis=(0, 1)) - (14.60, 9.49)).max() < 0.5
    assert np.abs(zealots.mean(axis=(0, 1)) - (14.41, 16.76)).max() < 0.5
    assert env._fits(env.units[:, :, [core.X, core.Y]], env._stats[:, core.RADIUS]).all()  # all inside
    # "open": the open map the simulator had first, teams at (9, 16) and (23, 16); other maps have one layout.
    first = CombatEnv("6h_vs_8z", num_envs=64, seed=0, layout="open")
    assert first.pathable.all() and first.scenario.attack_point == (9.0, 16.0)
    assert np.abs(first.units[:, :6, [core.X, core.Y]].mean(axis=(0, 1)) - (9.0, 16.0)).max() < 0.5
    assert CombatEnv("2s3z", layout="open").scenario == CombatEnv("2s3z").scenario
    with pytest.raises(ValueError, match="unknown layout 'walled'; known: smac, open"):
        CombatEnv("6h_vs_8z", layout="walled")


def test_terrain_makes_moves_off_the_pathable_band_unavailable():
    for terrain, expected in ((True, False), (False, True)):
        env = battle("2s3z", keep=[0, 5], terrain=terrain)
        env.set_unit(0, 0, x=16.0, y=8.9)  # half a move south is y = 7.9, off the band
        env.set_unit(0, 5, x=FAR[0], y=FAR[1] - 10)
        obs, _, avail = env.observe()
        assert avail[0, 0, core.MOVE_SOUTH] == expected and avail[0, 0, core.MOVE_NORTH]
        assert obs[0, 0, 1] == float(expected)  # the observation's move flags are the mask's (N, S, E, W)


def test_a_unit_stops_at_a_wall_and_slides_along_it():
    radius = UNIT_TYPES["stalker"].radius
    env = battle("2s3z", keep=[0, 5], terrain=True)
    env.set_unit(0, 0, x=16.0, y=9.05)
    env.set_unit(0, 5, x=FAR[0], y=FAR[1] - 10)
    env.observe()
    act(env, a0=core.MOVE_SOUTH)
    y = figures(env, 0)["y"]
    # It walked south until its edge met the band's edge at y = 8, and no further.
    assert 8.0 + radius <= y < 8.0 + radius + env.clock.rate(UNIT_TYPES["stalker"].speed) * core.TICK
    assert figures(env, 0)["x"] == 16.0
    # A zealot chasing a target across the wall slides along it, keeping its x progress.
    env = battle("2s3z", keep=[2, 5], terrain=True)
    env.set_unit(0, 2, x=10.0, y=8.5)
    env.set_unit(0, 5, x=13.0, y=6.0)  # off the band (hand-placed), south-east of the zealot
    env.observe()
    act(env, a2=core.N_NON_TARGET_ACTIONS + 0)  # attack enemy 0 (slot 5, a stalker)
    zealot = figures(env, 2)
    assert zealot["x"] > 10.5 and zealot["y"] >= 8.0 + UNIT_TYPES["zealot"].radius


def test_zerglings_come_through_the_corridors_neck_and_nobody_stands_on_a_cliff():
    env = battle("6z_vs_24zerg", keep=[0, *range(6, 30)], terrain=True)
    env.set_unit(0, 0, x=4.47, y=4.33, hp=1e9)  # a zealot nothing can kill, at the zerglings' goal
    env.observe()
    ground = env._stats[:, core.AIR] == 0
    through = False
    for _ in range(40):
        act(env)
        positions = env.units[:, :, [core.X, core.Y]]
        alive = env.units[:, :, core.HP] > 0
        assert (env._fits(positions, env._stats[:, core.RADIUS]) | ~alive | ~ground).all()
        through |= bool((env.units[0, 6:, core.Y] < 12.0).any())
    assert through


def test_units_spawned_onto_cliffs_are_moved_clear():
    for scenario in ("6z_vs_24zerg", "2s3z", "MMM", "3s5z", "6h_vs_8z"):
        env = CombatEnv(scenario, num_envs=256, seed=1, start_jitter=3.0, terrain=True)
        ground = env._stats[:, core.AIR] == 0
        fits = env._fits(env.units[:, :, [core.X, core.Y]], env._stats[:, core.RADIUS])
        assert fits[:, ground].all(), scenario


# --------------------------------------------------------------------------- idle agents

@pytest.mark.parametrize("auto_acquire", [False, True])
def test_a_stopped_agent_fights_back_only_with_auto_acquire(auto_acquire):
    # 2s3z: agent 2 and enemy 7 are zealots, 3 apart; the enemy's AI attacks, the agent only stops.
    env = battle("2s3z", keep=[2, 7], auto_acquire=auto_acquire)
    env.set_unit(0, 2, x=4.0, y=4.0)
    env.set_unit(0, 7, x=7.0, y=4.0)
    rewards = [act(env)[3][0] for _ in range(4)]
    assert figures(env, 2)["shield"] < 50.0  # the enemy closed in and struck either way
    if auto_acquire:  # SC2: an idle unit attacks what comes near; the agent earned reward without an order
        assert figures(env, 7)["shield"] < 50.0 and sum(rewards) > 0.0
    else:  # SMAClite: a stopped unit does nothing
        assert figures(env, 7)["shield"] == 50.0 and sum(rewards) == 0.0


@pytest.mark.parametrize("auto_acquire", [False, True])
def test_an_agent_whose_target_dies_takes_the_nearest_next_one_only_with_auto_acquire(auto_acquire):
    # 3m: agent 0 shoots enemy slot 3 (1 hp left); enemies 4 (near) and 5 (farther) are within its scan range.
    env = battle("3m", keep=[0, 3, 4, 5], auto_acquire=auto_acquire)
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 3, x=8.0, y=4.0, hp=1.0)
    env.set_unit(0, 4, x=4.0, y=7.0)
    env.set_unit(0, 5, x=4.0, y=8.5)
    env.observe()
    act(env, a0=core.N_NON_TARGET_ACTIONS + 0)
    assert figures(env, 3)["hp"] == 0.0
    assert env.orders[0, 0, core.ORDER] == core.IDLE
    assert env.orders[0, 0, core.TARGET] == (4 if auto_acquire else -1)


def test_auto_acquire_leaves_moving_agents_and_the_enemy_ai_alone():
    # A moving agent does not stop to fight (SC2's move ignores enemies); the enemies' AI is the same.
    runs = []
    for auto_acquire in (False, True):
        env = battle("3m", keep=[0, 3], auto_acquire=auto_acquire)
        env.set_unit(0, 0, x=4.0, y=4.0)
        env.set_unit(0, 3, x=8.0, y=8.0)
        act(env, a0=MOVE_EAST)
        runs.append((figures(env, 0), figures(env, 3)))
    assert runs[0] == runs[1]
    assert runs[1][1]["hp"] == 45.0  # the moving agent never fired


# --------------------------------------------------------------------------- the built-in AI's scan range

def test_a_unit_scans_the_larger_of_five_and_its_weapon_range_and_five_under_smaclites_sets():
    # StarCraft II: Liberty's weapons keep the default minimum scan range, 5; the weapon's range wins
    # where it is longer. SMAClite (the sets "smac" and "ladder") scans 5 with every unit.
    for name, unit in UNIT_TYPES.items():
        assert unit.scan_range == max(5.0, unit.range), name
        for smaclite in ("smac", "ladder"):
            assert get_unit_type(name, unit_figures=smaclite).scan_range == 5.0, (name, smaclite)


@pytest.mark.parametrize("scenario, enemy, agent, distance, unit_figures, hit", [
    # An enemy stalker 6.2 from a zealot's centre, the zealot's edge 5.7 away: within 6, beyond 5.
    ("2s3z", 5, 2, 6.2, "liberty", True), ("2s3z", 5, 2, 6.2, "smac", False),
    # An enemy marauder 6.1 from a marine's centre, its edge 5.725 away.
    ("MMM", 10, 2, 6.1, "liberty", True), ("MMM", 10, 2, 6.1, "smac", False)])
def test_the_enemy_ai_picks_up_a_target_within_its_scan_range_of_six_only_with_the_games_rule(
        scenario, enemy, agent, distance, unit_figures, hit):
    # The enemy attack-moves west, to the attack point (9, 16), away from an agent standing east of it:
    # it fires only if it picks the agent up at once, which its weapon then reaches (range 6 + radii).
    env = battle(scenario, keep=[enemy, agent], unit_figures=unit_figures)
    env.set_unit(0, agent, x=20.0, y=16.0)
    env.set_unit(0, enemy, x=20.0 - distance, y=16.0)
    env.observe()
    untouched = figures(env, agent)["hp"] + figures(env, agent)["shield"]
    for _ in range(4):
        act(env)
    assert (figures(env, agent)["hp"] + figures(env, agent)["shield"] < untouched) == hit
    assert (env.orders[0, enemy, core.TARGET] == agent) == hit
    assert (figures(env, enemy)["x"] == 20.0 - distance) == hit  # it stands and shoots, or walks on


# --------------------------------------------------------------------------- availability

def test_attack_is_available_only_within_shooting_range():
    env = battle("3s_vs_3z", keep=[0, 1, 3, 4])
    env.set_unit(0, 0, x=4.0, y=4.0)
    env.set_unit(0, 1, x=4.0, y=20.0)
    env.set_unit(0, 3, x=4.0 + core.SHOOT_RANGE - 0.01, y=4.0)
    env.set_unit(0, 4, x=4.0, y=4.0 + core.SHOOT_RANGE + 0.01)
    obs, _, avail = env.observe()
    attack = core.N_NON_TARGET_ACTIONS
    assert avail[0, 0, attack + 0] and not avail[0, 0, attack + 1]
    # The enemy features' first entry ("attackable") agrees with the mask.
    enemy_feats = (env.obs_dim - 4 - (env.n_agents - 1) * (5 + env.ally_shield_bits) - 2) // env.n_enemies
    assert obs[0, 0, 4] == 1.0 and obs[0, 0, 4 + enemy_feats] == 0.0
    with pytest.raises(ValueError, match=r"env 0, agent 0: action 7 \(attack enemy 1\) is not available"):
        act(env, a0=attack + 1)


def test_dead_agents_can_only_no_op_and_see_nothing():
    env = battle("3s_vs_3z", keep=[0, 3])
    obs, state, avail = env.observe()
    for dead in (1, 2):
        assert avail[0, dead].tolist() == [True] + [False] * (env.n_actions - 1)
        assert not obs[0, dead].any()
    assert avail[0, 0, STOP] and not avail[0, 0, NO_OP]
    with pytest.raises(ValueError, match="agent 1: action 1 .stop. is not available; available: 0 .no-op."):
        env.step(np.array([[STOP, STOP, NO_OP]]))
    lenient = battle("3s_vs_3z", keep=[0, 3], invalid_action="stop")
    lenient.step(np.array([[NO_OP, STOP, STOP]]))  # the living agent's no-op becomes stop
    assert lenient.last_actions[0].tolist() == [STOP, NO_OP, NO_OP]


# --------------------------------------------------------------------------- episode ends

def test_win_when_every_enemy_dies_and_its_reward():
    env = battle("3s_vs_4z", keep=[0, 1, 2, 3])
    for i in range(3):
        env.set_unit(0, i, x=4.0, y=4.0 + 2 * i)
    env.set_unit(0, 3, x=9.0, y=6.0, hp=1.0, shield=0.0)
    env.observe()
    attack = core.N_NON_TARGET_ACTIONS
    _, _, _, reward, done, info = act(env, a0=attack, a1=attack, a2=attack)
    assert done[0] and info["won"][0] and info["terminated"][0] and not info["truncated"][0]
    # 1 hp dealt (no overkill) + 10 for the kill + 200 for the win, then scaled.
    assert reward[0] == pytest.approx((1 + core.REWARD_KILL + core.REWARD_WIN) * env.reward_scale)
    assert info["dead_enemies"][0] == 4


def test_loss_when_every_agent_dies():
    env = battle("3s_vs_3z", keep=[0, 3])
    env.set_unit(0, 0, x=4.0, y=4.0, hp=1.0, shield=0.0)
    env.set_unit(0, 3, x=4.0 + touching("zealot", "stalker"), y=4.0)
    env.observe()
    _, _, _, reward, done, info = act(env)
    assert done[0] and info["terminated"][0] and not info["won"][0] and not info["truncated"][0]
    assert reward[0] == 0.0


def test_timeout_is_a_truncated_loss():
    env = battle("3s_vs_3z", keep=[0, 3], episode_limit=3)
    env.set_unit(0, 0, x=2.0, y=2.0)
    env.set_unit(0, 3, x=FAR[0], y=FAR[1])
    env.observe()
    for step in range(1, 4):
        env.set_unit(0, 3, x=FAR[0], y=FAR[1])
        _, _, _, _, done, info = act(env)
        assert done[0] == (step == 3)
    assert info["truncated"][0] and not info["terminated"][0] and not info["won"][0]
    assert info["episode_length"][0] == 3


def test_a_side_left_with_only_medivacs_has_lost():
    env0 = CombatEnv("MMM", num_envs=1)
    medivac, marines = mmm_slots(env0)
    enemy_medivac = env0.n_agents + medivac  # the enemy team mirrors the allies
    assert env0.unit_types[enemy_medivac].name == "medivac"
    # Allies: only the medivac. Enemies: a marine too. The allies lose at once.
    env = battle("MMM", keep=[medivac, env0.n_agents + marines[0]])
    env.set_unit(0, medivac, x=4.0, y=4.0)
    env.observe()
    _, _, _, _, done, info = act(env)
    assert done[0] and not info["won"][0]
    # Allies: a marine; enemies: only their medivac. The allies win.
    env = battle("MMM", keep=[marines[0], enemy_medivac])
    env.set_unit(0, marines[0], x=4.0, y=4.0)
    env.observe()
    _, _, _, reward, done, info = act(env)
    assert done[0] and info["won"][0]
    assert reward[0] == pytest.approx(core.REWARD_WIN * env.reward_scale)


def test_a_flawless_win_returns_twenty():
    # The scale is SMAC's: all enemy hp and shield, 10 per kill and 200 for the win make 20.
    for scenario, max_reward in [("2s3z", 1020), ("3s5z", 1510), ("MMM", 1015), ("3s_vs_4z", 840),
                                 ("6z_vs_24zerg", 1280)]:
        assert CombatEnv(scenario, num_envs=1).reward_scale == pytest.approx(20 / max_reward)
