"""Battle scenarios, as data.

The paper's six StarCraft II micromanagement battles plus small ones for fast tests.
Episode limits default to the paper's (Table 1 of its appendix). Map size, start points and
the point the built-in AI attack-moves to follow SMAClite's versions of the SMAC maps;
the maps here are open (no terrain), bounded rectangles.

Adding a scenario is adding one entry to ``SCENARIOS``.
"""

from __future__ import annotations

from dataclasses import dataclass

from envs.combat.units import UnitType, get_unit_type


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
    description: str = ""

    @property
    def ally_types(self) -> list[UnitType]:
        return [get_unit_type(name) for name, count in self.allies for _ in range(count)]

    @property
    def enemy_types(self) -> list[UnitType]:
        return [get_unit_type(name) for name, count in self.enemies for _ in range(count)]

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
        Scenario("2s3z", (("stalker", 2), ("zealot", 3)), (("stalker", 2), ("zealot", 3)), 120,
                 description="2 stalkers and 3 zealots a side (symmetric)"),
        Scenario("MMM", (("marauder", 2), ("marine", 7), ("medivac", 1)),
                 (("marauder", 2), ("marine", 7), ("medivac", 1)), 120,
                 description="1 medivac, 2 marauders, 7 marines a side (symmetric)"),
        Scenario("3s5z", (("stalker", 3), ("zealot", 5)), (("stalker", 3), ("zealot", 5)), 150,
                 description="3 stalkers and 5 zealots a side (symmetric)"),
        Scenario("3s_vs_4z", (("stalker", 3),), (("zealot", 4),), 150,
                 description="3 stalkers against 4 zealots: kite or lose"),
        Scenario("6h_vs_8z", (("hydralisk", 6),), (("zealot", 8),), 200,
                 description="6 hydralisks against 8 zealots"),
        Scenario("6z_vs_24zerg", (("zealot", 6),), (("zergling", 24),), 200,
                 ally_start=(19.04, 19.12), enemy_start=(27.91, 28.24), attack_point=(4.47, 4.33),
                 description="6 zealots against 24 zerglings (SMAC's 'corridor', here on an open map)"),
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
