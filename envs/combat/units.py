"""Unit types of the combat simulator, as data.

Figures are those of SMAC's maps, which load StarCraft II's Liberty mod alone (the same at builds
4.6.2 and 4.10): the agents are the maps' own ``*_RL`` units with Liberty's figures, the enemies
Liberty's stock units (results/fidelity_units/README.md). ``FIGURE_CHANGES["ladder"]`` holds the
units the simulator had first, the ladder's figures (Legacy of the Void multiplayer, as SMAClite
and Liquipedia quote them): the stalker, the medivac and the hydralisk differ. Time is in Faster
seconds, as Liquipedia quotes it (one is 1.4 game seconds, see ``clock``): figures the game's data
gives per game second (heal, energy) are converted; the env's clock turns them all into the
kernels' game seconds. Distances are in map units, ``size`` is the unit's diameter.
The ``scan_range`` in which the built-in AI and idle agents pick targets is the game's: the larger
of the weapon's minimum scan range (Liberty's is 5 for every weapon here) and its range, so stalkers
and marauders scan 6.
A unit's weapon ``range`` is measured edge to edge, as in the game: a unit can hit a target
whose centre is within ``range + own radius + target radius``.

Adding a unit type is adding one entry to ``UNIT_TYPES``; the env's ``unit_overrides`` changes
figures of existing ones for one battle (an experiment of its own).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from envs.combat.clock import FASTER

MELEE_RANGE = 0.1  # SC2 melee weapons reach 0.1 beyond the two units' edges

# Unit attributes that bonus damage refers to.
LIGHT, ARMORED, BIOLOGICAL, MECHANICAL = "light", "armored", "biological", "mechanical"


@dataclass(frozen=True)
class UnitType:
    """One unit type's figures. Healers (``heal_rate > 0``) never deal damage."""

    name: str
    hp: float
    armor: float
    speed: float  # map units per (Faster) second
    size: float  # diameter
    attributes: frozenset[str]
    shield: float = 0.0
    damage: float = 0.0  # per hit, before armor
    bonus: dict[str, float] = field(default_factory=dict)  # extra damage per hit vs attribute
    hits: int = 1  # hits per attack (a zealot strikes twice)
    cooldown: float = 0.0  # seconds between attacks
    range: float = MELEE_RANGE  # weapon (or heal) range, edge to edge
    air: bool = False  # flying units neither block nor are blocked by ground units
    targets_air: bool = True  # whether the weapon can hit flying units
    hp_regen: float = 0.0  # hp per second, always on (zerg)
    heal_rate: float = 0.0  # hp per second restored to the heal target
    heal_per_energy: float = 0.0  # hp restored per point of energy
    energy_max: float = 0.0
    energy_start: float = 0.0
    energy_regen: float = 0.0  # energy per second
    scan_range: float = 5.0  # how far the built-in AI looks for targets; the game's: max(5, range)
    # A healer that, moving, flies no faster than its team's slowest living fighter: SMAClite's rule
    # ("healers shouldn't overtake allies"), which StarCraft II does not have; the "ladder" set's.
    keeps_pace: bool = False

    @property
    def radius(self) -> float:
        return self.size / 2

    @property
    def is_healer(self) -> bool:
        return self.heal_rate > 0

    def damage_per_hit(self, target: UnitType) -> float:
        """Damage of one hit on ``target`` before armor, with bonuses; 0 if it cannot hit it."""
        if self.is_healer or (target.air and not self.targets_air):
            return 0.0
        return self.damage + sum(amount for attr, amount in self.bonus.items() if attr in target.attributes)


UNIT_TYPES: dict[str, UnitType] = {
    unit.name: unit
    for unit in (
        UnitType(
            # Liberty's Particle Disruptors: 10 (+4 armored) every 1.44 game s (1.03 Faster s).
            "stalker", hp=80, shield=80, armor=1, damage=10, bonus={ARMORED: 4}, cooldown=1.44 / FASTER,
            range=6, speed=4.13, size=1.25, attributes=frozenset({ARMORED, MECHANICAL}), scan_range=6,
        ),
        UnitType(
            "zealot", hp=100, shield=50, armor=1, damage=8, hits=2, cooldown=0.86,
            range=MELEE_RANGE, speed=3.15, size=1.0, attributes=frozenset({LIGHT, BIOLOGICAL}),
            targets_air=False,
        ),
        UnitType(
            "marine", hp=45, armor=0, damage=6, cooldown=0.61, range=5, speed=3.15, size=0.75,
            attributes=frozenset({LIGHT, BIOLOGICAL}),
        ),
        UnitType(
            # Marauders' Punisher Grenades hit ground units only.
            "marauder", hp=125, armor=1, damage=10, bonus={ARMORED: 10}, cooldown=1.07, range=6,
            speed=3.15, size=1.125, attributes=frozenset({ARMORED, BIOLOGICAL}), targets_air=False, scan_range=6,
        ),
        UnitType(
            # The game's 9 hp and 0.5625 energy per game second: 12.6 and 0.7875 per Faster second
            # (Liquipedia's Medivac: 12.6 hp/s). At 3 hp per energy, healing costs 4.2 energy a second.
            # Liberty's speed, 2.75 a game second (LibertyMulti's is 2.5).
            "medivac", hp=150, armor=1, range=4, speed=2.75 * FASTER, size=1.5,
            attributes=frozenset({ARMORED, MECHANICAL}), air=True, heal_rate=9.0 * FASTER,
            heal_per_energy=3.0, energy_max=200, energy_start=50, energy_regen=0.5625 * FASTER,
        ),
        UnitType(
            # SMAC's Hydralisk_RL: 80 hp (the ladder's has 90). Zerg regeneration: 0.38 hp per Faster
            # second (0.27 per game second).
            "hydralisk", hp=80, armor=0, damage=12, cooldown=0.59, range=5, speed=3.15,
            size=1.25, attributes=frozenset({LIGHT, BIOLOGICAL}), hp_regen=0.38,
        ),
        UnitType(
            "zergling", hp=35, armor=0, damage=5, cooldown=0.497, range=MELEE_RANGE, speed=4.13,
            size=0.75, attributes=frozenset({LIGHT, BIOLOGICAL}), targets_air=False, hp_regen=0.38,
        ),
    )
}


# The sets of figures the simulator has, the default first. "liberty": UNIT_TYPES as above, SMAC's maps
# as StarCraft II plays them. "smac": the same but SMAClite's scan range of 5 for every unit, the
# default until the game's scan rule was read (runs of 2s3z, MMM and 3s_vs_4z that name it keep their
# battles; elsewhere it is the same battle as "liberty"). "ladder": the units the simulator had first,
# the ladder's figures as SMAClite quotes them (except the hydralisk's 80 hp), SMAClite's scan range and
# its healer that keeps pace. Runs record the set (vbc.py), so their battles outlive a change.
UNIT_FIGURES = ("liberty", "smac", "ladder")
DEFAULT_UNIT_FIGURES = UNIT_FIGURES[0]
FIGURE_CHANGES: dict[str, dict[str, dict]] = {
    "liberty": {},
    "smac": {"stalker": {"scan_range": 5.0}, "marauder": {"scan_range": 5.0}},
    "ladder": {
        "stalker": {"damage": 13, "bonus": {ARMORED: 5}, "cooldown": 1.34, "scan_range": 5.0},
        "marauder": {"scan_range": 5.0},
        "medivac": {"speed": 3.5, "keeps_pace": True},
        "hydralisk": {"hp_regen": 0.0},
    },
}


# The figures unit_overrides may set: the numbers of a UnitType, and its bonus damage by attribute.
FIGURES = (*(f.name for f in dataclasses.fields(UnitType) if f.type in ("float", "int")), "bonus")
ATTRIBUTES = (LIGHT, ARMORED, BIOLOGICAL, MECHANICAL)

UnitOverrides = dict[str, dict]  # unit type -> figure -> value (bonus: attribute -> extra damage)


def _check_number(where: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0:
        raise ValueError(f"{where} must be a number >= 0, got {value!r}")


def check_unit_overrides(overrides: UnitOverrides | None) -> None:
    """A ValueError that names the problem, if ``overrides`` is not {unit type: {figure: value}}."""
    if overrides is None:
        return
    if not isinstance(overrides, dict):
        raise ValueError(f"unit_overrides must map unit types to {{figure: value}}, got {overrides!r}")
    for name, changes in overrides.items():
        if name not in UNIT_TYPES:
            raise ValueError(f"unit_overrides: unknown unit type {name!r}; known unit types: {', '.join(UNIT_TYPES)}")
        if not isinstance(changes, dict):
            raise ValueError(f"unit_overrides[{name!r}] must map figures to values, got {changes!r}")
        for figure, value in changes.items():
            where = f"unit_overrides[{name!r}][{figure!r}]"
            if figure not in FIGURES:
                raise ValueError(f"unit_overrides[{name!r}]: unknown figure {figure!r}; figures: {', '.join(FIGURES)}")
            if figure != "bonus":
                _check_number(where, value)
                continue
            if not isinstance(value, dict) or any(a not in ATTRIBUTES for a in value):
                raise ValueError(f"{where} must map attributes ({', '.join(ATTRIBUTES)}) to extra damage, "
                                 f"got {value!r}")
            for attribute, amount in value.items():
                _check_number(f"{where}[{attribute!r}]", amount)


def check_unit_figures(unit_figures: str) -> None:
    """A ValueError that names the known sets, if ``unit_figures`` is not one."""
    if unit_figures not in UNIT_FIGURES:
        raise ValueError(f"unknown unit_figures {unit_figures!r}; known: {', '.join(UNIT_FIGURES)}")


def get_unit_type(name: str, overrides: UnitOverrides | None = None,
                  unit_figures: str = DEFAULT_UNIT_FIGURES) -> UnitType:
    """The unit type called ``name`` in the set ``unit_figures``, with the figures ``overrides``
    gives it; a ValueError lists the known unit types (or sets) otherwise."""
    check_unit_figures(unit_figures)
    check_unit_overrides(overrides)
    try:
        unit = UNIT_TYPES[name]
    except KeyError:
        raise ValueError(f"unknown unit type {name!r}; known unit types: {', '.join(UNIT_TYPES)}") from None
    changes = {**FIGURE_CHANGES[unit_figures].get(name, {}), **(overrides or {}).get(name, {})}
    return dataclasses.replace(unit, **changes)
