"""The battle renderer: frame layout, units, bars, dead units, communication and attack lines.

Checks count pixels of the renderer's own colours in small neighbourhoods of where a map point
should be drawn (``(row, col) = (H - y * ppu, x * ppu)``, see envs/combat/render.py), so they
do not depend on fonts or on exact rasterisation.
"""

from __future__ import annotations

import numpy as np
import pytest

from envs.combat import CombatEnv
from envs.combat import render as R
from envs.combat.render import caption_height, render_battle

PPU = 20  # the renderer's default pixels per map unit, used by CombatEnv.render()
MARINE_R_PX = 0.375 * PPU  # a marine's radius in pixels


def to_pixel(env: CombatEnv, x: float, y: float) -> tuple[int, int]:
    """(row, col) of map point (x, y) in a frame drawn at PPU."""
    return round(env.height * PPU - y * PPU), round(x * PPU)


def count(frame: np.ndarray, colour: tuple[int, int, int], rows: tuple[int, int], cols: tuple[int, int]) -> int:
    """Pixels of exactly ``colour`` in frame[rows[0]:rows[1], cols[0]:cols[1]]."""
    patch = frame[max(rows[0], 0): rows[1], max(cols[0], 0): cols[1]]
    return int(np.all(patch == np.array(colour, dtype=np.uint8), axis=-1).sum())


def count_near(frame: np.ndarray, colour: tuple[int, int, int], centre: tuple[int, int], half: int) -> int:
    """Pixels of ``colour`` in the square of side 2 * half + 1 around ``centre`` (row, col)."""
    r, c = centre
    return count(frame, colour, (r - half, r + half + 1), (c - half, c + half + 1))


def park(env: CombatEnv) -> None:
    """Spread every unit along the map's south (allies) and north (enemies) edges, far from the middle."""
    for u in range(env.n_units):
        k = u if u < env.n_agents else u - env.n_agents
        env.set_unit(0, u, x=2.0 + 3.0 * k, y=2.0 if u < env.n_agents else env.height - 2.0)


@pytest.fixture
def env() -> CombatEnv:
    """3 marines a side, every unit parked away from the middle of the map."""
    e = CombatEnv("3m", seed=0, render_mode="rgb_array")
    park(e)
    return e


# ---------------------------------------------------------------------------- frame and modes
def test_frame_shape_and_dtype(env):
    frame = env.render()
    assert env.width == env.height == 32.0
    assert frame.dtype == np.uint8
    assert frame.shape == (32 * PPU + caption_height(PPU), 32 * PPU, 3)
    # The map sits above the caption strip, whose background is CAPTION_BG.
    assert count(frame, R.CAPTION_BG, (32 * PPU, frame.shape[0]), (0, frame.shape[1])) > 0
    assert count(frame, R.GROUND, (0, 32 * PPU), (0, frame.shape[1])) > 0.8 * (32 * PPU) ** 2


def test_frame_size_follows_pixels_per_unit(env):
    names = [t.name for t in env.unit_types]
    frame = render_battle(env.snapshot(), names, (env.width, env.height), pixels_per_unit=7)
    assert frame.shape == (32 * 7 + caption_height(7), 32 * 7, 3)


def test_terrain_cliffs_are_drawn_where_the_map_has_them():
    open_map = CombatEnv("2s3z", seed=0, render_mode="rgb_array", terrain=False).render()
    assert count(open_map, R.CLIFF, (0, 32 * PPU), (0, 32 * PPU)) == 0
    env = CombatEnv("2s3z", seed=0, render_mode="rgb_array", terrain=True)
    frame = env.render()
    # SMAClite's band: y = 8..24 is ground, the rest cliff (rows count from the top, y from the bottom).
    assert count_near(frame, R.CLIFF, to_pixel(env, 4.5, 4.5), 5) == 121
    assert count_near(frame, R.CLIFF, to_pixel(env, 2.5, 12.5), 5) == 0
    assert count(frame, R.CLIFF, (0, 32 * PPU), (0, 32 * PPU)) == 16 * 32 * PPU ** 2


def test_render_without_render_mode_returns_none():
    assert CombatEnv("3m", seed=0).render() is None


def test_unknown_render_mode_is_an_error():
    with pytest.raises(ValueError, match="render_mode"):
        CombatEnv("3m", seed=0, render_mode="human")


# ---------------------------------------------------------------------------- units
def test_ally_and_enemy_drawn_at_their_positions_in_team_colours(env):
    enemy = env.n_agents
    env.set_unit(0, 0, x=8.0, y=8.0)
    env.set_unit(0, enemy, x=24.0, y=20.0)
    frame = env.render()
    ally_px, enemy_px = to_pixel(env, 8.0, 8.0), to_pixel(env, 24.0, 20.0)
    half = 5  # well inside a marine's 7.5 px radius

    assert count_near(frame, R.ALLY, ally_px, half) > 30
    assert count_near(frame, R.ENEMY, ally_px, half) == 0
    assert count_near(frame, R.ENEMY, enemy_px, half) > 30
    assert count_near(frame, R.ALLY, enemy_px, half) == 0


def test_moving_a_unit_moves_its_colour(env):
    env.set_unit(0, 0, x=8.0, y=8.0)
    before = env.render()
    env.set_unit(0, 0, x=20.0, y=14.0)
    after = env.render()
    old_px, new_px = to_pixel(env, 8.0, 8.0), to_pixel(env, 20.0, 14.0)

    assert count_near(before, R.ALLY, old_px, 5) > 30
    assert count_near(before, R.ALLY, new_px, 5) == 0
    assert count_near(after, R.ALLY, old_px, 5) == 0
    assert count_near(after, R.ALLY, new_px, 5) > 30


def test_north_is_up(env):
    # A unit further north (larger y) is drawn in an upper row.
    env.set_unit(0, 0, x=16.0, y=24.0)
    frame = env.render()
    rows = np.flatnonzero(np.all(frame[:, 15 * PPU: 17 * PPU] == np.array(R.ALLY, np.uint8), axis=-1).any(axis=1))
    assert rows.size > 0
    assert abs(rows.mean() - (32 - 24) * PPU) < 3


# ---------------------------------------------------------------------------- health bars
def bar_pixels(frame: np.ndarray, centre: tuple[int, int]) -> tuple[int, int]:
    """(filled, empty) pixels of the health bar above a marine centred at ``centre``."""
    r, c = centre
    rows = (r - round(MARINE_R_PX) - 12, r - round(MARINE_R_PX))  # the bar sits just above the body
    cols = (c - 2 * PPU, c + 2 * PPU)
    return count(frame, R.HP_FILL, rows, cols), count(frame, R.HP_EMPTY, rows, cols)


def test_health_bar_full_at_full_hp(env):
    env.set_unit(0, 0, x=16.0, y=16.0)
    filled, empty = bar_pixels(env.render(), to_pixel(env, 16.0, 16.0))
    assert filled > 20
    assert empty == 0


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.75])
def test_health_bar_fill_follows_hp(env, fraction):
    hp_max = env.unit_types[0].hp
    centre = to_pixel(env, 16.0, 16.0)
    env.set_unit(0, 0, x=16.0, y=16.0)
    full, _ = bar_pixels(env.render(), centre)
    env.set_unit(0, 0, hp=fraction * hp_max)
    filled, empty = bar_pixels(env.render(), centre)

    assert filled / full == pytest.approx(fraction, abs=0.1)
    assert filled / (filled + empty) == pytest.approx(fraction, abs=0.1)


def test_enemy_health_bar_too(env):
    enemy = env.n_agents
    env.set_unit(0, enemy, x=20.0, y=20.0, hp=0.5 * env.unit_types[enemy].hp)
    filled, empty = bar_pixels(env.render(), to_pixel(env, 20.0, 20.0))
    assert filled > 0 and empty > 0
    assert filled / (filled + empty) == pytest.approx(0.5, abs=0.1)


def test_dead_unit_not_drawn_in_team_colour(env):
    enemy = env.n_agents
    env.set_unit(0, 0, x=10.0, y=10.0, hp=0.0)
    env.set_unit(0, enemy, x=22.0, y=22.0, hp=0.0)
    frame = env.render()
    for x, y in ((10.0, 10.0), (22.0, 22.0)):
        centre = to_pixel(env, x, y)
        assert count_near(frame, R.ALLY, centre, 10) == 0
        assert count_near(frame, R.ENEMY, centre, 10) == 0
        assert count_near(frame, R.DEAD, centre, 10) > 0  # a grey cross instead
        assert bar_pixels(frame, centre) == (0, 0)  # and no health bar


# ---------------------------------------------------------------------------- communication lines
def comm_env(env: CombatEnv) -> tuple[int, int, int]:
    """Agents 0 and 1 six map units apart on one row; returns the row and the columns between them."""
    env.set_unit(0, 0, x=10.0, y=16.0)
    env.set_unit(0, 1, x=16.0, y=16.0)
    row, c0 = to_pixel(env, 10.0, 16.0)
    _, c1 = to_pixel(env, 16.0, 16.0)
    return row, c0 + PPU, c1 - PPU  # leave the bodies out


def test_comm_pairs_draw_comm_lines_between_agents(env):
    row, c0, c1 = comm_env(env)
    pairs = np.zeros((env.n_agents, env.n_agents), dtype=bool)
    pairs[1, 0] = True  # agent 0's message reached agent 1
    frame = env.render(comm_pairs=pairs)

    between = count(frame, R.COMM, (row - 3, row + 4), (c0, c1))
    assert between > (c1 - c0) // 2  # dashed: more than half the length is drawn
    # Only that pair: no line towards agent 2, parked at the south edge, so none outside the band.
    total = count(frame, R.COMM, (0, frame.shape[0]), (0, frame.shape[1]))
    band = count(frame, R.COMM, (row - 3, row + 4), (c0 - PPU, c1 + PPU))
    assert total == band


def test_comm_pairs_either_direction_draws_the_same_line(env):
    comm_env(env)
    a = np.zeros((env.n_agents, env.n_agents), dtype=bool)
    b = a.copy()
    a[1, 0] = True
    b[0, 1] = True
    np.testing.assert_array_equal(env.render(comm_pairs=a), env.render(comm_pairs=b))


def test_no_comm_pixels_without_communication(env):
    comm_env(env)
    silent = np.zeros((env.n_agents, env.n_agents), dtype=bool)
    for frame in (env.render(comm_pairs=silent), env.render(), env.render(comm_pairs=None)):
        assert count(frame, R.COMM, (0, frame.shape[0]), (0, frame.shape[1])) == 0


def test_no_comm_line_to_a_dead_agent(env):
    comm_env(env)
    env.set_unit(0, 1, hp=0.0)
    env.set_unit(0, 2, hp=0.0)
    frame = env.render(comm_pairs=np.ones((env.n_agents, env.n_agents), dtype=bool))
    assert count(frame, R.COMM, (0, frame.shape[0]), (0, frame.shape[1])) == 0


def test_wrong_shaped_comm_pairs_is_an_error(env):
    with pytest.raises(ValueError, match="comm_pairs"):
        env.render(comm_pairs=np.ones((env.n_agents - 1, env.n_agents - 1), dtype=bool))
    with pytest.raises(ValueError, match="comm_pairs"):
        env.render(comm_pairs=np.ones(env.n_agents, dtype=bool))


def test_snapshot_missing_a_key_is_an_error(env):
    snapshot = env.snapshot()
    del snapshot["hp"]
    with pytest.raises(ValueError, match="hp"):
        render_battle(snapshot, [t.name for t in env.unit_types], (env.width, env.height))


def test_snapshot_with_wrong_length_is_an_error(env):
    snapshot = env.snapshot()
    snapshot["x"] = snapshot["x"][:-1]
    with pytest.raises(ValueError, match="x"):
        render_battle(snapshot, [t.name for t in env.unit_types], (env.width, env.height))


# ---------------------------------------------------------------------------- healers (MMM)
def extent(frame: np.ndarray, centre: tuple[int, int], direction: tuple[int, int]) -> int:
    """Steps from ``centre`` along ``direction`` (drow, dcol) until the first ground or grid pixel."""
    background = (np.array(R.GROUND, np.uint8), np.array(R.GRID, np.uint8))
    r, c = centre
    k = 0
    while not any(np.array_equal(frame[r + k * direction[0], c + k * direction[1]], b) for b in background):
        k += 1
    return k


def test_medivac_drawn_as_a_diamond():
    env = CombatEnv("MMM", seed=0, render_mode="rgb_array")
    park(env)
    medivac = next(u for u, t in enumerate(env.unit_types) if t.name == "medivac" and u < env.n_agents)
    marauder = next(u for u, t in enumerate(env.unit_types) if t.name == "marauder" and u < env.n_agents)
    env.set_unit(0, medivac, x=15.0, y=15.0)
    env.set_unit(0, marauder, x=23.0, y=15.0)
    frame = env.render()
    med_px, mar_px = to_pixel(env, 15.0, 15.0), to_pixel(env, 23.0, 15.0)

    # Drawn: a pale team tint inside an ally-coloured outline (flying units are not filled circles).
    tint = R._blend(R.ALLY, R.GROUND, R.AIR_TINT)
    assert count_near(frame, tint, med_px, 20) > 200
    assert count_near(frame, R.ALLY, med_px, 20) > 50
    assert count_near(frame, tint, mar_px, 20) == 0

    # A diamond reaches further along the axes than along the diagonals (by 2 steps to 1 step);
    # a circle, like the marauder's, by sqrt(2).
    def axis_over_diagonal(centre):
        axis = np.mean([extent(frame, centre, d) for d in ((0, 1), (0, -1), (1, 0))])
        diagonal = np.mean([extent(frame, centre, d) for d in ((1, 1), (1, -1))])
        return axis / diagonal

    assert axis_over_diagonal(med_px) > 1.75
    assert axis_over_diagonal(mar_px) < 1.6
    # The diamond covers about the circle's area: it reaches beyond the medivac's radius along the axes.
    assert extent(frame, med_px, (0, 1)) > env.unit_types[medivac].radius * PPU


# ---------------------------------------------------------------------------- attack and heal lines
def step_until_fired(env: CombatEnv, shooter: int, actions: np.ndarray, max_steps: int = 6) -> dict:
    """Step with ``actions`` until ``shooter`` has fired (or healed) during a step; returns the snapshot."""
    for _ in range(max_steps):
        env.step(actions[None])
        snap = env.snapshot()
        if snap["fired_at"][shooter] >= 0:
            return snap
    raise AssertionError(f"unit {shooter} did not fire within {max_steps} steps")


def line_box(env: CombatEnv, snap: dict, a: int, b: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """Rows and columns of a small box around the midpoint of the segment from unit a to unit b."""
    r, c = to_pixel(env, (snap["x"][a] + snap["x"][b]) / 2, (snap["y"][a] + snap["y"][b]) / 2)
    return (r - 6, r + 7), (c - 6, c + 7)


def test_attack_lines_appear_after_units_fire(env):
    enemy = env.n_agents
    env.set_unit(0, 0, x=10.0, y=16.0)
    env.set_unit(0, enemy, x=15.0, y=16.0)  # in range of the marine's rifle
    _, _, avail = env.observe()
    attack = 6 + 0  # attack enemy 0
    assert avail[0, 0, attack]

    snap = env.snapshot()
    assert (snap["fired_at"] == -1).all()
    rows, cols = line_box(env, snap, 0, enemy)
    assert count(env.render(), R.ALLY, rows, cols) == 0  # nobody has fired yet: no line

    stop = 1
    snap = step_until_fired(env, 0, np.array([attack, stop, stop]))
    assert snap["fired_at"][0] == enemy
    frame = env.render()
    rows, cols = line_box(env, snap, 0, enemy)
    assert count(frame, R.ALLY, rows, cols) >= 6  # a thin ally-coloured line through the midpoint
    if snap["fired_at"][enemy] == 0:  # the enemy marine fired back: its line is in its own colour
        assert count(frame, R.ENEMY, rows, cols) >= 6


def test_heal_lines_are_green():
    env = CombatEnv("MMM", seed=0, render_mode="rgb_array")
    park(env)
    medivac = next(u for u, t in enumerate(env.unit_types) if t.name == "medivac" and u < env.n_agents)
    env.set_unit(0, 0, x=12.0, y=16.0, hp=40.0)
    env.set_unit(0, medivac, x=16.0, y=16.0)
    _, _, avail = env.observe()
    heal = 6 + 0  # a healer's 6 + k heals ally k
    assert avail[0, medivac, heal]

    actions = np.ones(env.n_agents, dtype=np.int64)  # everyone else stops
    actions[medivac] = heal
    snap = step_until_fired(env, medivac, actions)
    assert snap["fired_at"][medivac] == 0
    rows, cols = line_box(env, snap, medivac, 0)
    frame = env.render()
    assert count(frame, R.HEAL, rows, cols) >= 6
    assert count(frame, R.ALLY, rows, cols) == 0  # healing is not drawn as an attack
