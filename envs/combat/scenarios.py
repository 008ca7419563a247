"""Battle scenarios, as data.

The paper's six StarCraft II micromanagement battles plus small ones for fast tests.
Episode limits default to the paper's (Table 1 of its appendix). Map size, start points and the
point the built-in AI attack-moves to follow SMAC's map files (their ``Objects``). The terrain is
SMAClite's where it has the map: 2s3z's, MMM's and 3s5z's band, which the map files' cells
(``t3CellFlags``) match one for one, and corridor's, about a cell wider than the file's cells;
6h_vs_8z's arena is its map file's. The small battles are open maps (SMAC's 3m map has 2s3z's
band). Terrain is which cells of one map unit ground units may stand on; it applies while the
env's ``terrain`` option is on (the default; off, every map is an open, bounded rectangle).

Adding a scenario is adding one entry to ``SCENARIOS``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from envs.combat.units import UNIT_FIGURES, UnitType, get_unit_type

# Terrain as the pathable cells of each row of the map, y = 0 (south) upwards: one
# [x_start, x_end) run per row, (0, 0) for a row without any.
# SMAClite's "SIMPLE" terrain (its 2s3z, 3s5z and MMM): a band 16 units high across the map.
SIMPLE_BAND = tuple((0, 32) if 8 <= y < 24 else (0, 0) for y in range(32))
# SMAClite's "CORRIDOR" (SMAC's corridor, our 6z_vs_24zerg): a wide area in the north-east
# (the zerglings' start), a narrow neck about 4 units wide at y = 12-13, x = 11-15, and a
# strip in the south-west down to the zerglings' attack point.
CORRIDOR = ((0, 0), (2, 14), (1, 14), (1, 13), (1, 13), (1, 13), (1, 13), (1, 13), (1, 13), (1, 13), (1, 13),
            (1, 14), (2, 15), (11, 26), (12, 27), (13, 28), (13, 29), (12, 30), (11, 31), (11, 31), (11, 31),
            (11, 31), (12, 31), (13, 31), (14, 31), (15, 31), (16, 31), (17, 31), (18, 31), (19, 31), (20, 30),
            (0, 0))

# SMAC's 6h_vs_8z (its map file's t3CellFlags): an octagonal arena of 152 cells walled off in the middle
# of the map, rows 8-9 and 18-19 at x 10-19 and rows 10-17 at x 8-21; the hydralisks start 1.5 from its
# south wall, the zealots 7.3 north of them.
ARENA_6H_VS_8Z = tuple((10, 20) if y in (8, 9, 18, 19) else (8, 22) if 10 <= y < 18 else (0, 0) for y in range(32))

# The env's layout option: "smac", each map's layout as SMAC's map file has it; "open", for the maps
# whose layout differs from it (Scenario.open_layout), an open map with the teams at (9, 16) and (23, 16)
# as SMAClite lays its maps out, which the simulator's 6h_vs_8z had first.
LAYOUTS = ("smac", "open")
DEFAULT_LAYOUT = LAYOUTS[0]
OPEN_LAYOUT = {"ally_start": (9.0, 16.0), "enemy_start": (23.0, 16.0), "attack_point": (9.0, 16.0), "terrain": ()}


@dataclass(frozen=True)
class Scenario:
    """Which units fight where. Units are listed in agent order (SMAC's order of unit ids)."""

    name: str
    allies: tuple[tuple[str, int], ...]  # (unit type name, count), in agent order
    enemies: tuple[tuple[str, int], ...]
    episode_limit: int  # agent steps before a timeout (a loss)
    map_size: tuple[float, float] = (32.0, 32.0)
    ally_start: tuple[float, float] = (9.0, 16.0)
    enemy_start: tuple[float, float] = (23.0, 16.0)
    attack_point: tuple[float, float] = (9.0, 16.0)  # where the enemy attack-moves to
    terrain: tuple[tuple[int, int], ...] = ()  # pathable [x_start, x_end) per map row; () = open map
    description: str = ""
    open_layout: bool = False  # whether the layout option's "open" changes this map (OPEN_LAYOUT)

    def with_layout(self, layout: str) -> Scenario:
        """This scenario under the env's ``layout`` option; a ValueError names the layouts otherwise."""
        if layout not in LAYOUTS:
            raise ValueError(f"unknown layout {layout!r}; known: {', '.join(LAYOUTS)}")
        return replace(self, **OPEN_LAYOUT) if layout == "open" and self.open_layout else self

    def pathing_grid(self) -> np.ndarray:
        """bool [height, width]: cell [y, x] (one map unit square) is pathable; all True without terrain."""
        width, height = int(self.map_size[0]), int(self.map_size[1])
        if not self.terrain:
            return np.ones((height, width), dtype=bool)
        if len(self.terrain) != height:
            raise ValueError(f"scenario {self.name}: terrain has {len(self.terrain)} rows, the map {height}")
        grid = np.zeros((height, width), dtype=bool)
        for y, (start, end) in enumerate(self.terrain):
            grid[y, start:end] = True
        return grid

    def ally_types(self, **figures) -> list[UnitType]:
        """The agents' unit types, one per slot; ``figures``: ``units.get_unit_type``'s overrides and
        unit_figures."""
        return [get_unit_type(name, **figures) for name, count in self.allies for _ in range(count)]

    def enemy_types(self, **figures) -> list[UnitType]:
        """The enemies' unit types, one per slot (``ally_types``)."""
        return [get_unit_type(name, **figures) for name, count in self.enemies for _ in range(count)]

    @property
    def unit_names(self) -> set[str]:
        """The unit types that fight in this battle, on either side."""
        return {name for name, _ in (*self.allies, *self.enemies)}

    def same_units(self, unit_figures: str, other: str) -> bool:
        """Whether the sets of figures ``unit_figures`` and ``other`` give this battle's units the same figures."""
        return all(get_unit_type(name, unit_figures=unit_figures) == get_unit_type(name, unit_figures=other)
                   for name in self.unit_names)

    @property
    def depends_on_unit_figures(self) -> bool:
        """Whether a unit of this battle has figures that differ between the sets of ``unit_figures``."""
        return not all(self.same_units(UNIT_FIGURES[0], other) for other in UNIT_FIGURES[1:])

    @property
    def n_agents(self) -> int:
        return sum(count for _, count in self.allies)

    @property
    def n_enemies(self) -> int:
        return sum(count for _, count in self.enemies)

    @property
    def unit_type_names(self) -> list[str]:
        """Unit types that get a one-hot in observations and state, in one-hot order.

        As in SMAC: maps whose allies are all of one type carry no type bits; otherwise the
        allies' types, alphabetically (SMAC's order: marauder, marine, medivac; stalker,
        zealot), and enemies must be of those types.
        """
        names = sorted({name for name, _ in self.allies})
        return names if len(names) > 1 else []


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        # The paper's six battles.
        Scenario("2s3z", (("stalker", 2), ("zealot", 3)), (("stalker", 2), ("zealot", 3)), 120, terrain=SIMPLE_BAND,
                 description="2 stalkers and 3 zealots a side (symmetric)"),
        Scenario("MMM", (("marauder", 2), ("marine", 7), ("medivac", 1)),
                 (("marauder", 2), ("marine", 7), ("medivac", 1)), 120, terrain=SIMPLE_BAND,
                 description="1 medivac, 2 marauders, 7 marines a side (symmetric)"),
        Scenario("3s5z", (("stalker", 3), ("zealot", 5)), (("stalker", 3), ("zealot", 5)), 150, terrain=SIMPLE_BAND,
                 description="3 stalkers and 5 zealots a side (symmetric)"),
        # SMAC's 3s_vs_4z is an open map; its 6h_vs_8z's layout is its map file's (ARENA_6H_VS_8Z).
        Scenario("3s_vs_4z", (("stalker", 3),), (("zealot", 4),), 150,
                 description="3 stalkers against 4 zealots: kite or lose"),
        Scenario("6h_vs_8z", (("hydralisk", 6),), (("zealot", 8),), 200, ally_start=(14.60, 9.49),
                 enemy_start=(14.41, 16.76), attack_point=(14.60, 9.49), terrain=ARENA_6H_VS_8Z, open_layout=True,
                 description="6 hydralisks against 8 zealots in a small walled arena"),
        Scenario("6z_vs_24zerg", (("zealot", 6),), (("zergling", 24),), 200,
                 ally_start=(19.04, 19.12), enemy_start=(27.91, 28.24), attack_point=(4.47, 4.33), terrain=CORRIDOR,
                 description="6 zealots against 24 zerglings (SMAC's 'corridor'; its neck with terrain=True)"),
        # Small battles for fast tests and quick experiments (SMAC has maps of these names).
        Scenario("3m", (("marine", 3),), (("marine", 3),), 60,
                 description="3 marines a side (symmetric, small)"),
        Scenario("2m_vs_1z", (("marine", 2),), (("zealot", 1),), 150,
                 description="2 marines against 1 zealot: kiting wins"),
        Scenario("3s_vs_3z", (("stalker", 3),), (("zealot", 3),), 150,
                 description="3 stalkers against 3 zealots"),
    )
}

ALIASES: dict[str, str] = {"corridor": "6z_vs_24zerg"}

PAPER_SCENARIOS: tuple[str, ...] = ("2s3z", "MMM", "3s5z", "3s_vs_4z", "6h_vs_8z", "6z_vs_24zerg")


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (or an alias of one); a ValueError lists the known ones."""
    scenario = SCENARIOS.get(ALIASES.get(name, name))
    if scenario is None:
        known = ", ".join(list(SCENARIOS) + [f"{a} (= {t})" for a, t in ALIASES.items()])
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {known}")
    enemy_names = {n for n, _ in scenario.enemies}
    type_names = scenario.unit_type_names
    if type_names and not enemy_names <= set(type_names):
        raise ValueError(f"scenario {scenario.name!r}: enemy types {sorted(enemy_names)} need type bits "
                         f"but allies' types are {type_names}")
    return scenario
