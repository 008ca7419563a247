"""The battle simulation: numba kernels over arrays of E battles.

Everything a battle is lives in three arrays, one row per battle, so that E battles advance in
one call (``numba.prange`` spreads them over the cores):

- ``units[E, U, F]`` float64: the dynamic figures of every unit, fields ``X .. GOAL_Y`` below;
  slots ``0 .. N-1`` are the agents (allies), ``N .. U-1`` the enemies.
- ``orders[E, U, K]`` int64: what each unit is doing (``ORDER``), at whom (``TARGET``), and
  whom it hit or healed during the last agent step (``FIRED``, for rendering).
- ``stats[U, S]`` float64 (shared by all battles): each slot's unit-type figures, plus the
  pair tables ``damage[U, U]`` (damage per hit before armor; 0 where a unit cannot hit the
  other) and ``reach[U, U]`` (centre distance within which the first can hit or heal the
  second: weapon range plus both radii).
- ``pathable[H, W]`` bool (shared): the map's cells of one map unit, ``[y, x]``, that ground
  units may stand on; an empty ``[0, 0]`` array for an open map, which skips every terrain check.

Time is in game seconds: a tick is one game loop, ``TICK`` of a game second, and one agent step is
``TICKS_PER_STEP`` of them (StarCraft II's and SMAC's, see ``clock``). The env writes the unit
figures into ``stats`` in game seconds, as its clock converts them. Each tick, in order:
1. the built-in AI picks targets for enemy units (attack-move, see ``_pick_targets``), and
   so do idle agents where the env's ``auto_acquire`` is on (their ``AUTO_ACQUIRE`` stat);
2. every unit with a target in reach fires (if its weapon is ready) or heals; every other
   unit with somewhere to go moves there at its speed. Firing is simultaneous: all intents
   are taken from the start-of-tick positions, then the hits land in slot order;
3. separation: overlapping ground units are pushed apart along the line between their
   centres, each by half the overlap (one pass; flying units take no part), and everyone is
   kept inside the map; then terrain: a ground unit whose footprint (its centre and the four
   points a radius away along the axes) would stand on an unpathable cell keeps its old y, or
   else its old x, or else its old place, so it slides along walls (see ``_resolve_terrain``);
4. timers: weapon cooldowns, shield regeneration (10 game seconds after the last damage, 2 per
   game second), zerg hp regeneration and energy regeneration; units at 0 hp are dead.
"""

from __future__ import annotations

import os

# numba's omp threading layer, when it starts its threads, sets the OpenMP thread count that torch
# reads too to numba's own (every core by default): OMP_NUM_THREADS=1, one thread for each of two
# runs on two cores, would stop holding for the learner, whose threads then spin against the other
# run's (gradient steps 50x slower). So numba starts as many threads as OMP_NUM_THREADS asks for,
# unless NUMBA_NUM_THREADS says otherwise (read when numba is first imported: here, usually).
_omp_threads = os.environ.get("OMP_NUM_THREADS", "")
if _omp_threads.isdigit() and int(_omp_threads) > 0 and "NUMBA_NUM_THREADS" not in os.environ:
    os.environ["NUMBA_NUM_THREADS"] = _omp_threads

import numpy as np  # noqa: E402
from numba import njit, prange  # noqa: E402

from envs.combat.clock import LOOPS_PER_SECOND, STEP_MUL  # noqa: E402

TICK = 1.0 / LOOPS_PER_SECOND  # game seconds per tick: one game loop
TICKS_PER_STEP = STEP_MUL  # ticks per agent step
MOVE_AMOUNT = 2.0  # a move action targets a point this far away
SHOOT_RANGE = 6.0  # attack/heal k is available when its target's centre is this close
SIGHT_RANGE = 9.0  # agents observe units whose centre is closer than this
# The game's data, in game seconds under both clocks (Liquipedia, "Plasma Shield"; 7.1 s and 2.8/s at Faster).
SHIELD_DELAY = 10.0  # game seconds without damage before shields regenerate
SHIELD_REGEN = 2.0  # shield points per game second
MIN_DAMAGE = 0.5  # SC2: armor never reduces a hit below this
REWARD_KILL = 10.0
REWARD_WIN = 200.0

# Actions (SMAC's order). A healer's 6 + k heals ally k instead of attacking enemy k.
NO_OP, STOP, MOVE_NORTH, MOVE_SOUTH, MOVE_EAST, MOVE_WEST = 0, 1, 2, 3, 4, 5
N_NON_TARGET_ACTIONS = 6
MOVE_DX = np.array([0.0, 0.0, 1.0, -1.0])  # north, south, east, west
MOVE_DY = np.array([1.0, -1.0, 0.0, 0.0])

# units[..., field]
X, Y, HP, SHIELD, ENERGY, COOLDOWN, SHIELD_WAIT, GOAL_X, GOAL_Y = range(9)
N_UNIT_FIELDS = 9
# orders[..., field]; ORDER is one of IDLE, MOVE, ATTACK (attack or heal TARGET)
ORDER, TARGET, FIRED = range(3)
N_ORDER_FIELDS = 3
IDLE, MOVE, ATTACK = 0, 1, 2
# stats[slot, field]
# AUTO_ACQUIRE > 0: an idle agent fights what comes near (CombatEnv's auto_acquire option).
# KEEPS_PACE > 0: a healer that, moving, keeps pace with its team's slowest fighter (UnitType.keeps_pace).
(HP_MAX, SHIELD_MAX, ARMOR, HITS, COOLDOWN_MAX, SPEED, RADIUS, AIR, HEALER, HP_REGEN,
 HEAL_RATE, HEAL_PER_ENERGY, ENERGY_MAX, ENERGY_REGEN, SCAN_RANGE, AUTO_ACQUIRE, KEEPS_PACE) = range(17)
N_STAT_FIELDS = 17


@njit(cache=True, inline="always")
def _dist(units, a, b):
    dx = units[b, X] - units[a, X]
    dy = units[b, Y] - units[a, Y]
    return np.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _is_attacking(orders, attacker, target):
    return orders[attacker, TARGET] == target  # (a moving unit has no target)


@njit(cache=True, inline="always")
def _cell_open(pathable, x, y):
    """Whether the cell under point (x, y) is pathable; points on the map's far edges count as
    the edge cells (the map's bounds are kept separately)."""
    h, w = pathable.shape
    ix = min(max(int(np.floor(x)), 0), w - 1)
    iy = min(max(int(np.floor(y)), 0), h - 1)
    return pathable[iy, ix]


@njit(cache=True, inline="always")
def _fits(pathable, x, y, r):
    """Whether a ground unit of radius r can stand at (x, y): its centre and the four points a
    radius away along the axes are on pathable cells."""
    return (_cell_open(pathable, x, y) and _cell_open(pathable, x - r, y) and _cell_open(pathable, x + r, y)
            and _cell_open(pathable, x, y - r) and _cell_open(pathable, x, y + r))


@njit(cache=True)
def units_fit(pathable, positions, radius):
    """``_fits`` over arrays, for start positions and checks: positions [n, U, 2] (x, y), radius [U]
    -> bool [n, U]."""
    n, n_units = positions.shape[0], positions.shape[1]
    fits = np.empty((n, n_units), dtype=np.bool_)
    for e in range(n):
        for u in range(n_units):
            fits[e, u] = _fits(pathable, positions[e, u, 0], positions[e, u, 1], radius[u])
    return fits


@njit(cache=True)
def _resolve_terrain(units, orders, stats, pathable, start_x, start_y):
    """Keep ground units off unpathable cells after a tick's movement: a unit that would stand on
    one keeps its start-of-tick y (sliding along x), or else its x (sliding along y), or else
    stays where it was; a unit that was moving and could not move at all has arrived (idle)."""
    for u in range(units.shape[0]):
        if units[u, HP] <= 0.0 or stats[u, AIR] > 0.0:
            continue
        x, y, r = units[u, X], units[u, Y], stats[u, RADIUS]
        if _fits(pathable, x, y, r):
            continue
        if _fits(pathable, x, start_y[u], r):
            units[u, Y] = start_y[u]
        elif _fits(pathable, start_x[u], y, r):
            units[u, X] = start_x[u]
        else:
            units[u, X], units[u, Y] = start_x[u], start_y[u]
            if orders[u, ORDER] == MOVE:
                orders[u, ORDER] = IDLE


@njit(cache=True)
def _pick_targets(units, orders, stats, damage, reach, n_agents, attack_x, attack_y):
    """Attack-move for every enemy unit, as SMAClite's built-in AI does; and, where the env's
    ``auto_acquire`` is on, the same choice of target for idle agents, who stay put without one.

    A unit keeps its target while the target lives and is in reach or is attacking it.
    Without one it picks, among foes it can hit that are within its scan range or are
    attacking it, the one with the best (priority, distance): healers first. A healer heals
    the most damaged teammate within its scan range. An enemy with no target moves on towards
    the attack point.
    """
    n_units = units.shape[0]
    for u in range(n_units):
        if units[u, HP] <= 0.0:
            continue
        enemy = u >= n_agents
        if not enemy and (stats[u, AUTO_ACQUIRE] == 0.0 or orders[u, ORDER] != IDLE):
            continue
        foes_from, foes_to = (0, n_agents) if enemy else (n_agents, n_units)
        team_from, team_to = (n_agents, n_units) if enemy else (0, n_agents)
        healer = stats[u, HEALER] > 0.0
        t = orders[u, TARGET]
        if t >= 0:  # keep or drop the current target
            if units[t, HP] <= 0.0:
                t = -1
            elif healer:
                if units[t, HP] >= stats[t, HP_MAX]:
                    t = -1
            elif _dist(units, u, t) > reach[u, t] and not _is_attacking(orders, t, u):
                t = -1
        if t < 0:  # look for a new one
            best_key0, best_key1 = 2.0, np.inf
            if healer:
                for v in range(team_from, team_to):
                    if v == u or units[v, HP] <= 0.0 or stats[v, HEALER] > 0.0:
                        continue
                    if units[v, HP] >= stats[v, HP_MAX]:
                        continue
                    d = _dist(units, u, v)
                    if d < stats[u, SCAN_RANGE] + stats[v, RADIUS]:
                        key0 = units[v, HP] / stats[v, HP_MAX]
                        if key0 < best_key0 or (key0 == best_key0 and d < best_key1):
                            best_key0, best_key1, t = key0, d, v
            else:
                for v in range(foes_from, foes_to):
                    if units[v, HP] <= 0.0 or damage[u, v] <= 0.0:
                        continue
                    d = _dist(units, u, v)
                    if d < stats[u, SCAN_RANGE] + stats[v, RADIUS] or _is_attacking(orders, v, u):
                        key0 = 0.0 if stats[v, HEALER] > 0.0 else 1.0
                        if key0 < best_key0 or (key0 == best_key0 and d < best_key1):
                            best_key0, best_key1, t = key0, d, v
        orders[u, TARGET] = t
        if not enemy:  # an idle agent keeps its IDLE order, with or without a target
            continue
        if t >= 0:
            orders[u, ORDER] = ATTACK
        else:
            orders[u, ORDER] = MOVE
            units[u, GOAL_X] = attack_x
            units[u, GOAL_Y] = attack_y


@njit(cache=True)
def _land_hit(units, stats, target, amount):
    """One hit of ``amount`` on ``target``: shields absorb first, armor reduces what reaches hp.

    Returns (damage dealt, whether the hit killed). Overkill is not counted.
    """
    if units[target, HP] <= 0.0:
        return 0.0, False
    dealt = 0.0
    if stats[target, SHIELD_MAX] > 0.0:
        units[target, SHIELD_WAIT] = SHIELD_DELAY
        absorbed = min(amount, units[target, SHIELD])
        units[target, SHIELD] -= absorbed
        amount -= absorbed
        dealt += absorbed
    if amount > 0.0:
        to_hp = min(max(amount - stats[target, ARMOR], MIN_DAMAGE), units[target, HP])
        units[target, HP] -= to_hp
        dealt += to_hp
    return dealt, units[target, HP] <= 0.0


@njit(cache=True)
def _tick(units, orders, stats, damage, reach, pathable, n_agents, width, height, attack_x, attack_y,
          fired, new_x, new_y):
    """Advance one battle by one tick; returns the reward (damage to enemies + kill bonuses)."""
    n_units = units.shape[0]
    _pick_targets(units, orders, stats, damage, reach, n_agents, attack_x, attack_y)

    # Slowest living fighter of each team, for the healers that keep pace with it when they move.
    slowest_ally, slowest_enemy = np.inf, np.inf
    for u in range(n_units):
        if units[u, HP] > 0.0 and stats[u, HEALER] == 0.0:
            if u < n_agents:
                slowest_ally = min(slowest_ally, stats[u, SPEED])
            else:
                slowest_enemy = min(slowest_enemy, stats[u, SPEED])

    # Intents, all from the start-of-tick positions.
    for u in range(n_units):
        fired[u] = -1
        new_x[u] = units[u, X]
        new_y[u] = units[u, Y]
        if units[u, HP] <= 0.0:
            continue
        order = orders[u, ORDER]
        goal_x, goal_y, stop_at = units[u, X], units[u, Y], 0.0
        if order == ATTACK or (order == IDLE and orders[u, TARGET] >= 0):  # ordered, or engaged while idle
            t = orders[u, TARGET]
            if units[t, HP] <= 0.0:  # target died: idle (with auto_acquire it picks the next one itself)
                orders[u, ORDER] = IDLE
                orders[u, TARGET] = -1
                continue
            if _dist(units, u, t) <= reach[u, t]:  # in reach: stand and fire when ready
                if stats[u, HEALER] > 0.0 or (units[u, COOLDOWN] <= 0.0 and damage[u, t] > 0.0):
                    fired[u] = t
                continue
            goal_x, goal_y, stop_at = units[t, X], units[t, Y], reach[u, t] - 1e-3
        elif order == MOVE:
            goal_x, goal_y = units[u, GOAL_X], units[u, GOAL_Y]
        else:
            continue
        dx, dy = goal_x - units[u, X], goal_y - units[u, Y]
        d = np.sqrt(dx * dx + dy * dy)
        speed = stats[u, SPEED]
        if stats[u, KEEPS_PACE] > 0.0 and order == MOVE:
            speed = min(speed, slowest_ally if u < n_agents else slowest_enemy)
        step = min(speed * TICK, d - stop_at)
        if step > 0.0:
            new_x[u] = units[u, X] + dx / d * step
            new_y[u] = units[u, Y] + dy / d * step
        if order == MOVE and step >= d:  # arrived: idle from here on (the same as a finished move)
            orders[u, ORDER] = IDLE

    # Hits and heals land.
    reward = 0.0
    for u in range(n_units):
        t = fired[u]
        if t < 0:
            continue
        orders[u, FIRED] = t
        if stats[u, HEALER] > 0.0:
            heal = min(stats[u, HEAL_RATE] * TICK, stats[t, HP_MAX] - units[t, HP],
                       units[u, ENERGY] * stats[u, HEAL_PER_ENERGY])
            if units[t, HP] > 0.0 and heal > 0.0:
                units[t, HP] += heal
                units[u, ENERGY] -= heal / stats[u, HEAL_PER_ENERGY]
            continue
        for _ in range(int(stats[u, HITS])):
            dealt, killed = _land_hit(units, stats, t, damage[u, t])
            if t >= n_agents:  # only damage to enemies is rewarded
                reward += dealt + (REWARD_KILL if killed else 0.0)

    # Movement, then separation of ground units, then the map's edges and its terrain.
    for u in range(n_units):  # swapped: new_x, new_y keep the start-of-tick positions, for the terrain
        units[u, X], new_x[u] = new_x[u], units[u, X]
        units[u, Y], new_y[u] = new_y[u], units[u, Y]
    for a in range(n_units):
        if units[a, HP] <= 0.0 or stats[a, AIR] > 0.0:
            continue
        for b in range(a + 1, n_units):
            if units[b, HP] <= 0.0 or stats[b, AIR] > 0.0:
                continue
            dx, dy = units[b, X] - units[a, X], units[b, Y] - units[a, Y]
            d = np.sqrt(dx * dx + dy * dy)
            overlap = stats[a, RADIUS] + stats[b, RADIUS] - d
            if overlap <= 0.0:
                continue
            if d < 1e-9:  # exactly on top of each other: part them along x
                nx, ny = 1.0, 0.0
            else:
                nx, ny = dx / d, dy / d
            units[a, X] -= nx * overlap / 2
            units[a, Y] -= ny * overlap / 2
            units[b, X] += nx * overlap / 2
            units[b, Y] += ny * overlap / 2
    for u in range(n_units):
        r = stats[u, RADIUS]
        units[u, X] = min(max(units[u, X], r), width - r)
        units[u, Y] = min(max(units[u, Y], r), height - r)
    if pathable.shape[0] > 0:
        _resolve_terrain(units, orders, stats, pathable, new_x, new_y)

    # Timers. A weapon fires when its cooldown is <= 0; the fraction of a tick it was late
    # carries over into the next cooldown, so attack rates match the figures on average.
    for u in range(n_units):
        if units[u, HP] <= 0.0:
            units[u, HP] = 0.0
            units[u, SHIELD] = 0.0
            orders[u, ORDER] = IDLE
            orders[u, TARGET] = -1
            continue
        if fired[u] >= 0 and stats[u, HEALER] == 0.0:
            units[u, COOLDOWN] += stats[u, COOLDOWN_MAX] - TICK
        elif units[u, COOLDOWN] <= 0.0:
            units[u, COOLDOWN] = 0.0
        else:
            units[u, COOLDOWN] -= TICK
        if stats[u, SHIELD_MAX] > 0.0:
            if units[u, SHIELD_WAIT] > 0.0:
                units[u, SHIELD_WAIT] = max(units[u, SHIELD_WAIT] - TICK, 0.0)
            else:
                units[u, SHIELD] = min(units[u, SHIELD] + SHIELD_REGEN * TICK, stats[u, SHIELD_MAX])
        if stats[u, HP_REGEN] > 0.0:
            units[u, HP] = min(units[u, HP] + stats[u, HP_REGEN] * TICK, stats[u, HP_MAX])
        if stats[u, ENERGY_MAX] > 0.0:
            units[u, ENERGY] = min(units[u, ENERGY] + stats[u, ENERGY_REGEN] * TICK, stats[u, ENERGY_MAX])
    return reward


@njit(cache=True)
def _issue_orders(units, orders, stats, actions, n_agents):
    """Turn the agents' actions into unit orders (validity is checked before the kernel)."""
    for i in range(n_agents):
        a = actions[i]
        orders[i, FIRED] = -1
        if units[i, HP] <= 0.0 or a <= STOP:
            orders[i, ORDER] = IDLE
            orders[i, TARGET] = -1
        elif a < N_NON_TARGET_ACTIONS:
            orders[i, ORDER] = MOVE
            orders[i, TARGET] = -1
            units[i, GOAL_X] = units[i, X] + MOVE_DX[a - MOVE_NORTH] * MOVE_AMOUNT
            units[i, GOAL_Y] = units[i, Y] + MOVE_DY[a - MOVE_NORTH] * MOVE_AMOUNT
        else:
            k = a - N_NON_TARGET_ACTIONS
            orders[i, ORDER] = ATTACK
            orders[i, TARGET] = k if stats[i, HEALER] > 0.0 else n_agents + k


@njit(cache=True)
def _step_battle(units, orders, stats, damage, reach, pathable, actions, steps, e, n_agents, width, height,
                 attack_x, attack_y, episode_limit, reward_scale, reward, terminated, truncated, won):
    """Advance battle ``e`` by one agent step; fills reward, terminated, truncated, won [e].

    A side whose units are all dead or all healers has lost (SMAC's rule for MMM-type maps;
    checked for the allies first). Reaching ``episode_limit`` steps without a result is a
    truncation, and a loss. The reward (damage to enemies + 10 per kill + 200 for a win) is
    multiplied by ``reward_scale`` so that a flawless win returns 20.
    """
    n_units = units.shape[1]
    fired = np.empty(n_units, dtype=np.int64)
    new_x = np.empty(n_units)
    new_y = np.empty(n_units)
    _issue_orders(units[e], orders[e], stats, actions[e], n_agents)
    r = 0.0
    for _ in range(TICKS_PER_STEP):
        r += _tick(units[e], orders[e], stats, damage, reach, pathable, n_agents, width, height,
                   attack_x, attack_y, fired, new_x, new_y)
    ally_fighters, enemy_fighters = 0, 0
    for u in range(n_units):
        if units[e, u, HP] > 0.0 and stats[u, HEALER] == 0.0:
            if u < n_agents:
                ally_fighters += 1
            else:
                enemy_fighters += 1
    steps[e] += 1
    won[e] = ally_fighters > 0 and enemy_fighters == 0
    terminated[e] = ally_fighters == 0 or enemy_fighters == 0
    truncated[e] = (not terminated[e]) and steps[e] >= episode_limit
    if won[e]:
        r += REWARD_WIN
    reward[e] = r * reward_scale


# Two drivers over the battles: one spread over the cores, one serial for small batches,
# where starting threads costs more than it saves (and suffers most when cores are busy).
@njit(cache=True, parallel=True)
def step_battles(units, orders, stats, damage, reach, pathable, actions, steps, n_agents, width, height,
                 attack_x, attack_y, episode_limit, reward_scale, reward, terminated, truncated, won):
    for e in prange(units.shape[0]):
        _step_battle(units, orders, stats, damage, reach, pathable, actions, steps, e, n_agents, width, height,
                     attack_x, attack_y, episode_limit, reward_scale, reward, terminated, truncated, won)


@njit(cache=True)
def step_battles_serial(units, orders, stats, damage, reach, pathable, actions, steps, n_agents, width, height,
                        attack_x, attack_y, episode_limit, reward_scale, reward, terminated, truncated, won):
    for e in range(units.shape[0]):
        _step_battle(units, orders, stats, damage, reach, pathable, actions, steps, e, n_agents, width, height,
                     attack_x, attack_y, episode_limit, reward_scale, reward, terminated, truncated, won)


@njit(cache=True)
def _observe_battle(units, stats, pathable, unit_type_id, last_actions, e, n_agents, n_actions,
                    width, height, n_type_bits, ally_shield_bits, enemy_shield_bits,
                    obs_last_action, obs_agent_id, state_last_action, obs, state, avail):
    """Write SMAC's observations, global state and availability masks of battle ``e``.

    Layouts (SMAC's, in this order; [..] only where the scenario has shields / type bits):
    obs   = 4 move flags | per enemy: attackable, dist, dx, dy, hp, [shield], [type]
            | per other ally: visible, dist, dx, dy, hp, [shield], [type], [last action]
            | own hp, [shield], [type] | [agent id one-hot]
            (distances over the sight range; units out of sight or dead are zeros;
            a dead agent's observation is all zeros)
    state = per ally: hp, cooldown (a healer's energy), x, y (from the map centre, over
            the map's size), [shield], [type] | per enemy: hp, x, y, [shield], [type]
            | [every agent's last action one-hot]
    avail = no-op (dead only) | stop | 4 moves (the point half a move away inside the map, on a
            pathable cell: SMAC's check)
            | attack enemy k (alive, centre within SHOOT_RANGE) or, for a healer, heal ally k
    """
    n_units = units.shape[1]
    n_enemies = n_units - n_agents
    enemy_feats = 5 + enemy_shield_bits + n_type_bits
    ally_feats = 5 + ally_shield_bits + n_type_bits + (n_actions if obs_last_action else 0)
    ally_base = 4 + n_enemies * enemy_feats
    own_base = ally_base + (n_agents - 1) * ally_feats
    ally_state_feats = 4 + ally_shield_bits + n_type_bits
    enemy_state_feats = 3 + enemy_shield_bits + n_type_bits
    cx, cy = width / 2, height / 2
    un = units[e]
    obs[e] = 0.0
    state[e] = 0.0
    avail[e] = False
    for i in range(n_agents):
        if un[i, HP] <= 0.0:
            avail[e, i, NO_OP] = True
            continue
        # Availability.
        avail[e, i, STOP] = True
        for m in range(4):
            px = un[i, X] + MOVE_DX[m] * MOVE_AMOUNT / 2
            py = un[i, Y] + MOVE_DY[m] * MOVE_AMOUNT / 2
            avail[e, i, MOVE_NORTH + m] = (0.0 <= px < width and 0.0 <= py < height
                                           and (pathable.shape[0] == 0 or _cell_open(pathable, px, py)))
        healer = stats[i, HEALER] > 0.0
        for k in range(n_actions - N_NON_TARGET_ACTIONS):
            t = k if healer else n_agents + k
            if t >= n_units or (healer and (t >= n_agents or t == i or stats[t, HEALER] > 0.0)):
                continue
            if un[t, HP] > 0.0 and _dist(un, i, t) <= SHOOT_RANGE:
                avail[e, i, N_NON_TARGET_ACTIONS + k] = True
        # Observation.
        o = obs[e, i]
        for m in range(4):
            o[m] = 1.0 if avail[e, i, MOVE_NORTH + m] else 0.0
        for k in range(n_enemies):
            t = n_agents + k
            d = _dist(un, i, t)
            if un[t, HP] <= 0.0 or d >= SIGHT_RANGE:
                continue
            b = 4 + k * enemy_feats
            # SMAC reads the flag from the attack action's slot, which for a healer
            # means "ally k is healable".
            o[b] = 1.0 if avail[e, i, N_NON_TARGET_ACTIONS + k] else 0.0
            o[b + 1] = d / SIGHT_RANGE
            o[b + 2] = (un[t, X] - un[i, X]) / SIGHT_RANGE
            o[b + 3] = (un[t, Y] - un[i, Y]) / SIGHT_RANGE
            o[b + 4] = un[t, HP] / stats[t, HP_MAX]
            b += 5
            if enemy_shield_bits:
                o[b] = un[t, SHIELD] / stats[t, SHIELD_MAX] if stats[t, SHIELD_MAX] > 0 else 0.0
                b += 1
            if n_type_bits:
                o[b + unit_type_id[t]] = 1.0
        j_pos = 0
        for j in range(n_agents):
            if j == i:
                continue
            b = ally_base + j_pos * ally_feats
            j_pos += 1
            d = _dist(un, i, j)
            if un[j, HP] <= 0.0 or d >= SIGHT_RANGE:
                continue
            o[b] = 1.0
            o[b + 1] = d / SIGHT_RANGE
            o[b + 2] = (un[j, X] - un[i, X]) / SIGHT_RANGE
            o[b + 3] = (un[j, Y] - un[i, Y]) / SIGHT_RANGE
            o[b + 4] = un[j, HP] / stats[j, HP_MAX]
            b += 5
            if ally_shield_bits:
                o[b] = un[j, SHIELD] / stats[j, SHIELD_MAX] if stats[j, SHIELD_MAX] > 0 else 0.0
                b += 1
            if n_type_bits:
                o[b + unit_type_id[j]] = 1.0
                b += n_type_bits
            if obs_last_action and last_actions[e, j] >= 0:  # (-1: no action yet, all zeros as in SMAC)
                o[b + last_actions[e, j]] = 1.0
        b = own_base
        o[b] = un[i, HP] / stats[i, HP_MAX]
        b += 1
        if ally_shield_bits:
            o[b] = un[i, SHIELD] / stats[i, SHIELD_MAX] if stats[i, SHIELD_MAX] > 0 else 0.0
            b += 1
        if n_type_bits:
            o[b + unit_type_id[i]] = 1.0
            b += n_type_bits
        if obs_agent_id:
            o[b + i] = 1.0
    # Global state.
    s = state[e]
    for u in range(n_units):
        if un[u, HP] <= 0.0:
            continue
        if u < n_agents:
            b = u * ally_state_feats
            s[b] = un[u, HP] / stats[u, HP_MAX]
            if stats[u, HEALER] > 0.0:
                s[b + 1] = un[u, ENERGY] / stats[u, ENERGY_MAX]
            elif stats[u, COOLDOWN_MAX] > 0.0:
                s[b + 1] = max(un[u, COOLDOWN], 0.0) / stats[u, COOLDOWN_MAX]
            b += 2
            shield_bits = ally_shield_bits
        else:
            b = n_agents * ally_state_feats + (u - n_agents) * enemy_state_feats
            s[b] = un[u, HP] / stats[u, HP_MAX]
            b += 1
            shield_bits = enemy_shield_bits
        s[b] = (un[u, X] - cx) / width
        s[b + 1] = (un[u, Y] - cy) / height
        b += 2
        if shield_bits:
            s[b] = un[u, SHIELD] / stats[u, SHIELD_MAX] if stats[u, SHIELD_MAX] > 0 else 0.0
            b += 1
        if n_type_bits:
            s[b + unit_type_id[u]] = 1.0
    if state_last_action:
        b = n_agents * ally_state_feats + n_enemies * enemy_state_feats
        for i in range(n_agents):
            if last_actions[e, i] >= 0:
                s[b + i * n_actions + last_actions[e, i]] = 1.0


@njit(cache=True, parallel=True)
def observe_battles(units, stats, pathable, unit_type_id, last_actions, env_ids, n_agents, n_actions,
                    width, height, n_type_bits, ally_shield_bits, enemy_shield_bits,
                    obs_last_action, obs_agent_id, state_last_action, obs, state, avail):
    for k in prange(env_ids.shape[0]):
        _observe_battle(units, stats, pathable, unit_type_id, last_actions, env_ids[k], n_agents, n_actions,
                        width, height, n_type_bits, ally_shield_bits, enemy_shield_bits,
                        obs_last_action, obs_agent_id, state_last_action, obs, state, avail)


@njit(cache=True)
def observe_battles_serial(units, stats, pathable, unit_type_id, last_actions, env_ids, n_agents, n_actions,
                           width, height, n_type_bits, ally_shield_bits, enemy_shield_bits,
                           obs_last_action, obs_agent_id, state_last_action, obs, state, avail):
    for k in range(env_ids.shape[0]):
        _observe_battle(units, stats, pathable, unit_type_id, last_actions, env_ids[k], n_agents, n_actions,
                        width, height, n_type_bits, ally_shield_bits, enemy_shield_bits,
                        obs_last_action, obs_agent_id, state_last_action, obs, state, avail)
