"""Top-down RGB frames of one battle, drawn with Pillow.

``render_battle`` turns a ``CombatEnv.snapshot()`` into a uint8 frame of shape
``(H + caption, W, 3)``: the map itself takes the top ``H = round(map height * pixels_per_unit)``
rows and ``W = round(map width * pixels_per_unit)`` columns, with north up; below it a caption
strip of ``caption_height(pixels_per_unit)`` rows gives the step number and how many units
of each team are alive. Keeping the caption below the map means that a map point ``(x, y)``
lies at pixel ``(row, col) = (H - y * ppu, x * ppu)`` whatever the caption's size.

What is drawn, bottom to top: the ground with a faint grid every 4 map units (unpathable
cells, where the map has terrain, in a dark cliff colour); dead units as
small grey crosses; communication lines (dashed orange, between agents whose messages got
through); attack lines (thin, team-coloured; healing in green); living units as filled
circles of their true radius in their team's colour (flying units, the healers, as a
team-outlined diamond over a pale tint, so that they read as air); a type label on each unit;
a health bar (green over dark red) above each living unit and, for shielded ones, a cyan
shield bar above that.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

# Colours (RGB). Team colours are saturated so that tests and eyes can tell them from the ground.
GROUND = (226, 218, 196)
GRID = (211, 202, 178)
CLIFF = (92, 84, 70)
ALLY = (40, 90, 220)
ALLY_EDGE = (20, 45, 120)
ENEMY = (210, 45, 40)
ENEMY_EDGE = (115, 20, 18)
HEAL = (30, 170, 60)
HP_FILL = (60, 200, 60)
HP_EMPTY = (110, 20, 20)
SHIELD_FILL = (0, 200, 235)
SHIELD_EMPTY = (25, 55, 70)
DEAD = (125, 125, 125)
COMM = (255, 160, 0)
LABEL = (255, 255, 255)
CAPTION_BG = (45, 45, 45)
CAPTION_FG = (235, 235, 235)

GRID_EVERY = 4.0  # map units between grid lines
AIR_TINT = 0.3  # how much team colour the inside of a flying unit's diamond gets
AIR_SCALE = float(np.sqrt(np.pi / 2))  # diamond half-diagonal per radius: the diamond covers the circle's area

# Short labels of the known unit types; zerglings get a lower-case "z" to differ from zealots.
TYPE_LABELS: dict[str, str] = {
    "stalker": "S",
    "zealot": "Z",
    "zergling": "z",
    "marine": "M",
    "marauder": "Ma",
    "medivac": "Me",
    "hydralisk": "H",
}

SNAPSHOT_KEYS = ("x", "y", "hp", "shield", "hp_max", "shield_max", "radius", "is_ally", "fired_at", "healer", "step")


def type_label(name: str) -> str:
    """The short label drawn on a unit of type ``name``: from ``TYPE_LABELS``, else its first letter, upper case."""
    return TYPE_LABELS.get(name, name[:1].upper())


def caption_height(pixels_per_unit: int = 20) -> int:
    """Rows of the caption strip below the map in a frame drawn at ``pixels_per_unit``."""
    return _caption_font_size(pixels_per_unit) + 6


def _caption_font_size(pixels_per_unit: int) -> int:
    return int(np.clip(round(pixels_per_unit * 0.65), 10, 20))


@lru_cache(maxsize=16)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    # Fonts are cached: loading one takes longer than drawing a whole frame.
    try:
        return ImageFont.load_default(size=size)
    except (OSError, ImportError):  # Pillow without FreeType: the fixed-size bitmap font
        return ImageFont.load_default()


@lru_cache(maxsize=8)
def _ground(width_px: int, height_px: int, pixels_per_unit: int) -> Image.Image:
    """The empty map (ground and grid), cached per frame size and copied for each frame."""
    image = Image.new("RGB", (width_px, height_px), GROUND)
    draw = ImageDraw.Draw(image)
    step = GRID_EVERY * pixels_per_unit
    for k in range(1, int(width_px / step) + 1):
        col = round(k * step)
        draw.line([(col, 0), (col, height_px - 1)], fill=GRID, width=1)
    for k in range(1, int(height_px / step) + 1):
        row = height_px - round(k * step)  # grid rows count from the map's south edge, like y
        draw.line([(0, row), (width_px - 1, row)], fill=GRID, width=1)
    return image


def _blend(colour: tuple[int, int, int], base: tuple[int, int, int], amount: float) -> tuple[int, int, int]:
    return tuple(round(b + (c - b) * amount) for c, b in zip(colour, base, strict=True))


def _dashed_line(draw: ImageDraw.ImageDraw, start: tuple[float, float], end: tuple[float, float],
                 fill: tuple[int, int, int], width: int, dash: float, gap: float) -> None:
    # Pillow has no dashed lines: draw the dashes one by one.
    (x0, y0), (x1, y1) = start, end
    length = float(np.hypot(x1 - x0, y1 - y0))
    if length == 0.0:
        return
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    s = 0.0
    while s < length:
        e = min(s + dash, length)
        draw.line([(x0 + ux * s, y0 + uy * s), (x0 + ux * e, y0 + uy * e)], fill=fill, width=width)
        s += dash + gap


def _check_inputs(snapshot: dict[str, np.ndarray], type_names: list[str], map_size: tuple[float, float],
                  pixels_per_unit: int) -> dict[str, np.ndarray]:
    missing = [k for k in SNAPSHOT_KEYS if k not in snapshot]
    if missing:
        raise ValueError(f"snapshot lacks {', '.join(missing)}; it needs {', '.join(SNAPSHOT_KEYS)}")
    arrays = {k: np.asarray(snapshot[k]) for k in SNAPSHOT_KEYS}
    n_units = len(type_names)
    for k in SNAPSHOT_KEYS[:-1]:
        if arrays[k].shape != (n_units,):
            raise ValueError(f"snapshot[{k!r}] must have shape ({n_units},), one entry per unit slot as in "
                             f"type_names, got {arrays[k].shape}")
    if len(map_size) != 2 or min(map_size) <= 0:
        raise ValueError(f"map_size must be (width, height), both > 0, got {map_size!r}")
    if isinstance(pixels_per_unit, bool) or not isinstance(pixels_per_unit, (int, np.integer)) or pixels_per_unit < 1:
        raise ValueError(f"pixels_per_unit must be a positive integer, got {pixels_per_unit!r}")
    return arrays


def render_battle(snapshot: dict[str, np.ndarray], type_names: list[str], map_size: tuple[float, float],
                  comm_pairs: np.ndarray | None = None, pixels_per_unit: int = 20,
                  pathable: np.ndarray | None = None) -> np.ndarray:
    """An RGB frame of one battle: uint8 ``(H + caption_height(pixels_per_unit), W, 3)``.

    ``snapshot`` is ``CombatEnv.snapshot()``: per unit slot (agents first, then enemies) the
    position ``x, y`` (map units, origin bottom-left), ``hp, shield, hp_max, shield_max,
    radius``, ``is_ally``, ``fired_at`` (slot hit or healed during the last step, -1 if none)
    and ``healer``, plus the scalar ``step``. ``type_names`` names each slot's unit type and
    ``map_size`` is ``(width, height)`` in map units; ``H, W`` are those times
    ``pixels_per_unit``, rounded. ``comm_pairs``, bool ``[N, N]`` over the N agents, with
    ``[i, j]`` meaning "agent j's message reached agent i", draws a dashed line between each
    such pair of living agents. ``pathable``, bool ``[height, width]`` map cells (``[y, x]``),
    draws the cells that are not as cliffs. See the module docstring for what is drawn.
    """
    s = _check_inputs(snapshot, type_names, map_size, pixels_per_unit)
    is_ally = s["is_ally"].astype(bool)
    n_agents = int(is_ally.sum())
    if comm_pairs is not None:
        comm_pairs = np.asarray(comm_pairs)
        if comm_pairs.shape != (n_agents, n_agents):
            raise ValueError(f"comm_pairs must have shape (n_agents, n_agents) = ({n_agents}, {n_agents}), "
                             f"got {comm_pairs.shape}")

    ppu = int(pixels_per_unit)
    width_px, height_px = round(map_size[0] * ppu), round(map_size[1] * ppu)
    cap_h = caption_height(ppu)
    frame = Image.new("RGB", (width_px, height_px + cap_h), CAPTION_BG)
    frame.paste(_ground(width_px, height_px, ppu), (0, 0))
    draw = ImageDraw.Draw(frame)
    if pathable is not None:
        for y, x in np.argwhere(~np.asarray(pathable, dtype=bool)):
            draw.rectangle([x * ppu, height_px - (y + 1) * ppu, (x + 1) * ppu - 1, height_px - y * ppu - 1], fill=CLIFF)

    # Pixel centres of the units; the image's rows grow southwards, the map's y northwards.
    px = s["x"] * ppu
    py = height_px - s["y"] * ppu
    rad = s["radius"] * ppu
    alive = s["hp"] > 0
    healer = s["healer"].astype(bool)
    n_units = len(type_names)
    line_w = max(1, round(ppu / 12))

    # Dead units first, so that a living unit standing on a corpse is drawn over it.
    for u in np.flatnonzero(~alive):
        a = max(2.0, 0.3 * ppu)
        draw.line([(px[u] - a, py[u] - a), (px[u] + a, py[u] + a)], fill=DEAD, width=line_w + 1)
        draw.line([(px[u] - a, py[u] + a), (px[u] + a, py[u] - a)], fill=DEAD, width=line_w + 1)

    # Lines go under the units so that they never hide one.
    if comm_pairs is not None:
        heard = comm_pairs.astype(bool)
        heard = heard | heard.T  # one line per pair, whichever way the message went
        for i in range(n_agents):
            for j in range(i + 1, n_agents):
                if heard[i, j] and alive[i] and alive[j]:
                    _dashed_line(draw, (px[j], py[j]), (px[i], py[i]), COMM, width=max(2, line_w + 1),
                                 dash=0.5 * ppu, gap=0.35 * ppu)
    for u in np.flatnonzero(alive):
        t = int(s["fired_at"][u])
        if 0 <= t < n_units and t != u:
            colour = HEAL if healer[u] else (ALLY if is_ally[u] else ENEMY)
            # Shifted a little to the shooter's right, so that two units firing at each other show two lines.
            dx, dy = px[t] - px[u], py[t] - py[u]
            norm = max(float(np.hypot(dx, dy)), 1e-9)
            ox, oy = -dy / norm * line_w, dx / norm * line_w
            draw.line([(px[u] + ox, py[u] + oy), (px[t] + ox, py[t] + oy)], fill=colour, width=line_w)

    # Ground units, then flying ones over them.
    living = np.flatnonzero(alive)
    order = np.concatenate([living[~healer[living]], living[healer[living]]])
    for u in order:
        fill, edge = (ALLY, ALLY_EDGE) if is_ally[u] else (ENEMY, ENEMY_EDGE)
        x, y, r = px[u], py[u], rad[u]
        if healer[u]:
            a = r * AIR_SCALE
            diamond = [(x, y - a), (x + a, y), (x, y + a), (x - a, y)]
            draw.polygon(diamond, fill=_blend(fill, GROUND, AIR_TINT), outline=fill, width=max(2, line_w + 1))
            text_colour = edge
        else:
            draw.ellipse([x - r, y - r, x + r, y + r], fill=fill, outline=edge, width=1)
            text_colour = LABEL
        label = type_label(type_names[u])
        # Sized to the unit, so that a label fits inside small units and is legible on big ones.
        font = _font(int(np.clip(round(min(1.5 * r, 2.2 * r / max(len(label), 1))), 8, 28)))
        left, top, right, bottom = draw.textbbox((0, 0), label, font=font)
        draw.text((x - (left + right) / 2, y - (top + bottom) / 2), label, fill=text_colour, font=font)

    # Bars last, so that a neighbour's body never covers them.
    bar_h = max(2, round(ppu / 7))
    for u in order:
        x, y, r = px[u], py[u], rad[u]
        reach = r * AIR_SCALE if healer[u] else r  # how far the body extends above the centre
        half = max(r, 0.4 * ppu)
        bottom = y - reach - 2
        bars = [(s["hp"][u] / s["hp_max"][u] if s["hp_max"][u] > 0 else 0.0, HP_FILL, HP_EMPTY)]
        if s["shield_max"][u] > 0:
            bars.append((s["shield"][u] / s["shield_max"][u], SHIELD_FILL, SHIELD_EMPTY))
        for frac, full, empty in bars:
            frac = float(np.clip(frac, 0.0, 1.0))
            top = bottom - bar_h
            draw.rectangle([x - half, top, x + half, bottom], fill=empty)
            if frac > 0:
                draw.rectangle([x - half, top, x - half + 2 * half * frac, bottom], fill=full)
            bottom = top - 1

    step = int(s["step"])
    allies_alive, enemies_alive = int(alive[is_ally].sum()), int(alive[~is_ally].sum())
    caption = (f"step {step}   allies {allies_alive}/{n_agents}   "
               f"enemies {enemies_alive}/{n_units - n_agents}")
    cap_font = _font(_caption_font_size(ppu))
    _, top, _, bottom = draw.textbbox((0, 0), caption, font=cap_font)
    draw.text((4, height_px + (cap_h - (top + bottom)) / 2), caption, fill=CAPTION_FG, font=cap_font)
    return np.asarray(frame, dtype=np.uint8).copy()
