"""SMAC-like StarCraft II micromanagement battles, batched (``CombatEnv``) or as a PettingZoo
ParallelEnv of one battle (``parallel_env``)."""

from envs.combat.env import CombatEnv
from envs.combat.parallel import CombatParallelEnv, parallel_env
from envs.combat.scenarios import ALIASES, PAPER_SCENARIOS, SCENARIOS, Scenario, get_scenario
from envs.combat.units import UNIT_TYPES, UnitType

__all__ = [
    "ALIASES", "PAPER_SCENARIOS", "SCENARIOS", "UNIT_TYPES", "CombatEnv", "CombatParallelEnv", "Scenario",
    "UnitType", "get_scenario", "parallel_env",
]
