"""How much game time one agent step is: StarCraft II's clock, or SMAClite's.

StarCraft II advances in game loops, 16 per game second; its data (and the editor) count game
seconds, which are real seconds at Normal speed. Faster, the ladder's speed and the one
Liquipedia quotes Legacy of the Void's figures at, runs 1.4 game seconds per real second (22.4
loops). SMAC advances 8 loops per agent step (``step_mul=8``): half a game second, 0.357 s of
Faster time. The kernels count time in game seconds (a tick is one loop, see ``core``); the unit
figures are in Faster seconds (``units``), and the clock says how many game seconds one of those
lasts:

- ``"sc2"`` (the default): StarCraft II's 1.4. A stalker (4.13 per second, 1.03 s between shots)
  moves 1.475 a step and fires every 2.88 steps.
- ``"smaclite"``: SMAClite's (and JaxMARL's SMAX's) 1: Liquipedia's Faster figures run per game
  second, so units move and fire 1.4 times as much per step as in StarCraft II (2.065, every
  2.06 steps), while shields, heals and energy, which SMAClite takes from the game's own
  Normal-speed figures, keep their rate per step; relative to the fighting they are 1.4 times
  weaker. Runs made before the clock existed ran under it.
"""

from __future__ import annotations

from dataclasses import dataclass

FASTER = 1.4  # game seconds per real second at Faster speed (Liquipedia, "Game Speed")
LOOPS_PER_SECOND = 16  # game loops per game second
STEP_MUL = 8  # game loops per agent step (SMAC's step_mul)


@dataclass(frozen=True)
class Clock:
    """How the unit figures' Faster seconds turn into the kernels' game seconds."""

    name: str
    game_seconds_per_second: float  # game seconds that one Faster second of a unit figure lasts

    def rate(self, per_second: float) -> float:
        """A unit figure per Faster second (speed, zerg regeneration), per game second."""
        return per_second / self.game_seconds_per_second

    def duration(self, seconds: float) -> float:
        """A unit figure in Faster seconds (weapon cooldown), in game seconds."""
        return seconds * self.game_seconds_per_second

    @staticmethod
    def data_rate(per_second: float) -> float:
        """A rate of the game's own data given per Faster second (heal, energy), per game second:
        SMAClite takes these at their game-second figures, so both clocks convert them alike."""
        return per_second / FASTER

    @property
    def step_seconds(self) -> float:
        """Faster seconds of unit figures that one agent step runs (real time at Faster speed, under "sc2")."""
        return STEP_MUL / LOOPS_PER_SECOND / self.game_seconds_per_second


CLOCKS: dict[str, Clock] = {clock.name: clock for clock in (Clock("sc2", FASTER), Clock("smaclite", 1.0))}


def get_clock(name: str) -> Clock:
    """The clock called ``name``; a ValueError names the allowed ones otherwise."""
    try:
        return CLOCKS[name]
    except (KeyError, TypeError):
        raise ValueError(f"clock must be one of {', '.join(map(repr, CLOCKS))}, got {name!r}") from None
