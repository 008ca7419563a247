"""CombatEnv: E SMAC-like battles of one scenario, advanced together as arrays."""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.combat import core
from envs.combat.clock import CLOCKS, get_clock
from envs.combat.scenarios import DEFAULT_LAYOUT, Scenario, get_scenario
from envs.combat.units import DEFAULT_UNIT_FIGURES, UnitOverrides

INVALID_ACTION_MODES = ("raise", "stop")
PARALLEL_MIN_ENVS = 16  # smaller batches run on one core: starting threads would cost more


class CombatEnv:
    """A batch of ``num_envs`` battles of one scenario, in the batched-env interface.

    ``obs, state, avail = env.reset(seed)`` gives float32 ``[E, N, obs_dim]``, float32
    ``[E, state_dim]`` and bool ``[E, N, n_actions]``; ``env.step(actions)`` takes int
    ``[E, N]`` and returns ``obs, state, avail, reward [E], done [E], info``.

    Finished battles reset themselves (``autoreset=True``, in the same step): where
    ``done[e]``, ``reward[e]`` is the last reward of the finished episode, while ``obs[e]``,
    ``state[e]`` and ``avail[e]`` already belong to the next episode. The finished episode's
    last observation, state and mask are in ``info["final_obs"]``, ``info["final_state"]``
    and ``info["final_avail"]`` (rows of battles that did not finish equal the returned
    ones), so that a learner can bootstrap from them after a time-limit truncation.
    With ``autoreset=False`` (collect, then reset) a finished battle keeps its last frame,
    the returned arrays are the final ones, and stepping again before ``reset()`` is an error.

    ``info`` holds, per battle: ``won`` (all enemy fighters dead), ``truncated`` (the episode
    limit was reached without a result: a loss; tell it apart from a termination),
    ``terminated``, ``episode_length``, ``dead_allies`` and ``dead_enemies`` (at the end of
    this step, before any reset).

    Rewards are SMAC's dense positive ones: damage dealt to enemies (shield absorbed plus hp
    lost, no overkill) + 10 per enemy killed + 200 for a win, scaled so that a flawless win
    returns 20 (shields that regenerate and are hit again are rewarded again).

    Options: ``episode_limit`` (default: the scenario's, from the paper), ``obs_last_action``
    (SMAC's: each visible ally's last action, one-hot, in the observation),
    ``obs_agent_id`` (the agent's own one-hot id at the end of its observation),
    ``state_last_action`` (SMAC's default: all agents' last actions at the end of the state),
    ``invalid_action`` ("raise": an unavailable action is a ValueError naming the battle,
    agent and action; "stop": it becomes stop, or no-op for a dead agent, as SMAClite does),
    ``start_jitter`` (map units by which a team's start point is shifted at random, each unit
    by a quarter of it, so that episodes differ), ``render_mode`` (None or "rgb_array"),
    ``auto_acquire`` (True, StarCraft II's rule: an idle agent, one that stopped, arrived or lost
    its target, attacks what comes within its scan range or attacks it, healers heal, chosen as
    the built-in AI chooses, and stays put otherwise; False, SMAClite's: it stands idle until told
    otherwise. Runs saved before this default changed ran with False and keep it: vbc.py's
    checkpoint format 1), ``terrain`` (True: the scenario's terrain, SMAClite's pathable cells of
    the SMAC map, where it has any: ground units cannot enter the other cells, a move towards one
    is unavailable as in SMAC, and units spawned onto one are moved towards their team's start
    point until they stand clear; False: an open map. Runs on terrain maps saved before this
    default changed ran with False and keep it: vbc.py's checkpoint formats 1 and 2), ``clock``
    ("sc2", StarCraft II's: one agent step is 8 game loops, half a game second, which is 0.357 s of
    the Faster-speed unit figures; "smaclite", SMAClite's: the figures run for 0.5 s a step, so units
    move and fire 1.4 times as much per step while shields, heals and energy keep their rate; see
    ``envs.combat.clock``. Runs saved before the clock existed ran under "smaclite" and keep it:
    vbc.py's checkpoint formats 1-4), ``unit_overrides`` (figures to change, by unit
    type, e.g. ``{"stalker": {"damage": 13, "bonus": {"armored": 5}}}``: an experiment of its own,
    named by them; see ``envs.combat.units.FIGURES``), ``unit_figures`` ("liberty", the default: the
    units of SMAC's maps, which load the Liberty mod alone, scanning for targets as the game does,
    within the larger of 5 and their weapon's range; "smac": the same, but every unit scans 5 as in
    SMAClite, the default before "liberty"; "ladder": the figures the simulator had first, the
    ladder's as SMAClite quotes them, where the stalker hits for 13 (+5 armored) every 1.34 s, the
    medivac flies at 3.5 and keeps pace with its team's slowest fighter (SMAClite's rule), the
    hydralisk does not regenerate and every unit scans 5; see results/fidelity_units/README.md.
    vbc.py records it in every run whose units differ between the sets, and runs of such battles
    saved before the option existed ran "ladder"), ``layout``
    ("smac", the default: the map's start points, attack point and terrain as SMAC's map file has
    them; "open": for 6h_vs_8z, whose map is a small walled arena, the open map with the teams at
    (9, 16) and (23, 16) that the simulator had first. vbc.py records it in every 6h_vs_8z run, and
    runs saved before it ran "open").
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1 / CLOCKS["sc2"].step_seconds}

    def __init__(
        self,
        scenario: str = "3s_vs_4z",
        num_envs: int = 1,
        seed: int | None = None,
        episode_limit: int | None = None,
        obs_last_action: bool = False,
        obs_agent_id: bool = False,
        state_last_action: bool = True,
        invalid_action: str = "raise",
        start_jitter: float = 1.0,
        render_mode: str | None = None,
        autoreset: bool = True,
        auto_acquire: bool = True,
        terrain: bool = True,
        clock: str = "sc2",
        unit_overrides: UnitOverrides | None = None,
        unit_figures: str = DEFAULT_UNIT_FIGURES,
        layout: str = DEFAULT_LAYOUT,
    ) -> None:
        self.scenario: Scenario = get_scenario(scenario).with_layout(layout)
        self.clock = get_clock(clock)
        # Checked where the unit types are made, below.
        self.unit_overrides, self.unit_figures = unit_overrides, unit_figures
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if invalid_action not in INVALID_ACTION_MODES:
            raise ValueError(f"invalid_action must be one of {INVALID_ACTION_MODES}, got {invalid_action!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        limit = self.scenario.episode_limit if episode_limit is None else episode_limit
        if not isinstance(limit, (int, np.integer)) or limit < 1:
            raise ValueError(f"episode_limit must be a positive integer, got {episode_limit!r}")
        if start_jitter < 0:
            raise ValueError(f"start_jitter must be >= 0, got {start_jitter!r}")

        sc = self.scenario
        self.num_envs = int(num_envs)
        self.episode_limit = int(limit)
        self.obs_last_action, self.obs_agent_id = bool(obs_last_action), bool(obs_agent_id)
        self.state_last_action = bool(state_last_action)
        self.invalid_action, self.start_jitter, self.render_mode = invalid_action, float(start_jitter), render_mode
        self.autoreset, self.auto_acquire = bool(autoreset), bool(auto_acquire)
        self.terrain = bool(terrain)
        # Frames per real second at Faster speed, what one step of this clock's figures lasts.
        self.metadata = {**self.metadata, "render_fps": 1 / self.clock.step_seconds}

        figures = {"overrides": unit_overrides, "unit_figures": unit_figures}
        ally_types, enemy_types = sc.ally_types(**figures), sc.enemy_types(**figures)
        self.unit_types = ally_types + enemy_types  # one per slot: agents first
        self.n_agents, self.n_enemies = sc.n_agents, sc.n_enemies
        self.n_units = self.n_agents + self.n_enemies
        has_healer = any(t.is_healer for t in ally_types)
        self.n_actions = core.N_NON_TARGET_ACTIONS + max(self.n_enemies, self.n_agents if has_healer else 0)
        self.width, self.height = map(float, sc.map_size)
        self.pathable = sc.pathing_grid() if self.terrain else np.ones((int(self.height), int(self.width)), dtype=bool)
        # Whether any cell is closed: open maps (and terrain off) skip every terrain check and the
        # kernels get an empty grid instead of the pathable one.
        self.has_terrain = bool(self.terrain and not self.pathable.all())
        self._terrain_cells = self.pathable if self.has_terrain else np.zeros((0, 0), dtype=bool)

        # Feature sizes, as SMAC computes them.
        self.n_type_bits = len(sc.unit_type_names)
        self.ally_shield_bits = int(any(t.shield > 0 for t in ally_types))
        self.enemy_shield_bits = int(any(t.shield > 0 for t in enemy_types))
        enemy_feats = 5 + self.enemy_shield_bits + self.n_type_bits
        ally_feats = 5 + self.ally_shield_bits + self.n_type_bits + (self.n_actions if self.obs_last_action else 0)
        own_feats = 1 + self.ally_shield_bits + self.n_type_bits + (self.n_agents if self.obs_agent_id else 0)
        self.obs_dim = 4 + self.n_enemies * enemy_feats + (self.n_agents - 1) * ally_feats + own_feats
        self.state_dim = (self.n_agents * (4 + self.ally_shield_bits + self.n_type_bits)
                          + self.n_enemies * (3 + self.enemy_shield_bits + self.n_type_bits)
                          + (self.n_agents * self.n_actions if self.state_last_action else 0))

        # Per-slot figures and pair tables shared by all battles; times in the kernels' game seconds.
        self._stats = np.zeros((self.n_units, core.N_STAT_FIELDS))
        c = self.clock
        for u, t in enumerate(self.unit_types):
            s = self._stats[u]
            s[core.HP_MAX], s[core.SHIELD_MAX], s[core.ARMOR], s[core.HITS] = t.hp, t.shield, t.armor, t.hits
            s[core.COOLDOWN_MAX], s[core.SPEED], s[core.RADIUS] = c.duration(t.cooldown), c.rate(t.speed), t.radius
            s[core.AIR], s[core.HEALER], s[core.HP_REGEN] = t.air, t.is_healer, c.rate(t.hp_regen)
            s[core.HEAL_RATE], s[core.HEAL_PER_ENERGY] = c.data_rate(t.heal_rate), t.heal_per_energy
            s[core.ENERGY_MAX], s[core.ENERGY_REGEN] = t.energy_max, c.data_rate(t.energy_regen)
            s[core.SCAN_RANGE], s[core.KEEPS_PACE] = t.scan_range, t.keeps_pace
            s[core.AUTO_ACQUIRE] = self.auto_acquire and u < self.n_agents
        is_ally = np.arange(self.n_units) < self.n_agents
        self._damage = np.array([[a.damage_per_hit(b) if is_ally[u] != is_ally[v] else 0.0
                                  for v, b in enumerate(self.unit_types)] for u, a in enumerate(self.unit_types)])
        self._reach = np.array([[a.range + a.radius + b.radius for b in self.unit_types] for a in self.unit_types])
        type_index = {name: i for i, name in enumerate(sc.unit_type_names)}
        self._unit_type_id = np.array([type_index.get(t.name, 0) for t in self.unit_types], dtype=np.int64)
        max_reward = (core.REWARD_KILL * self.n_enemies + core.REWARD_WIN
                      + sum(t.hp + t.shield for t in enemy_types))
        self.reward_scale = 20.0 / max_reward
        self._formation = self._start_formation()

        # The battles.
        E = self.num_envs
        self.units = np.zeros((E, self.n_units, core.N_UNIT_FIELDS))
        self.orders = np.full((E, self.n_units, core.N_ORDER_FIELDS), -1, dtype=np.int64)
        self.steps = np.zeros(E, dtype=np.int64)
        self.last_actions = np.full((E, self.n_agents), -1, dtype=np.int64)  # -1: none yet (zero one-hots)
        self._obs = np.zeros((E, self.n_agents, self.obs_dim), dtype=np.float32)
        self._state = np.zeros((E, self.state_dim), dtype=np.float32)
        self._avail = np.zeros((E, self.n_agents, self.n_actions), dtype=bool)
        self._reward = np.zeros(E)
        self._terminated = np.zeros(E, dtype=bool)
        self._truncated = np.zeros(E, dtype=bool)
        self._won = np.zeros(E, dtype=bool)
        self._finished = np.zeros(E, dtype=bool)  # only used without auto-reset
        self._all_envs = np.arange(E, dtype=np.int64)
        self._rng = np.random.default_rng(seed)
        self.reset_count = 0
        self.reset(seed=seed)

    # ------------------------------------------------------------------ episode control
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Start a new episode in every battle; ``seed`` reseeds the start-position jitter."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._reset_battles(self._all_envs)
        return self.observe()

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance every battle by one agent step (8 game loops); see the class docstring."""
        if self._finished.any():
            raise ValueError(f"battles {np.flatnonzero(self._finished).tolist()} have finished; "
                             "call reset() before stepping again (or use autoreset=True)")
        actions = self._check_actions(actions)
        self.last_actions[:] = actions
        step = core.step_battles if self.num_envs >= PARALLEL_MIN_ENVS else core.step_battles_serial
        step(
            self.units, self.orders, self._stats, self._damage, self._reach, self._terrain_cells, actions, self.steps,
            self.n_agents, self.width, self.height, *self.scenario.attack_point, self.episode_limit,
            self.reward_scale, self._reward, self._terminated, self._truncated, self._won,
        )
        self._observe(self._all_envs)
        done = self._terminated | self._truncated
        alive = self.units[:, :, core.HP] > 0
        info = {
            "won": self._won.copy(),
            "terminated": self._terminated.copy(),
            "truncated": self._truncated.copy(),
            "episode_length": self.steps.copy(),
            "dead_allies": (~alive[:, : self.n_agents]).sum(1),
            "dead_enemies": (~alive[:, self.n_agents:]).sum(1),
            "final_obs": self._obs.copy(),
            "final_state": self._state.copy(),
            "final_avail": self._avail.copy(),
        }
        if not self.autoreset:
            self._finished |= done
        elif done.any():
            self._reset_battles(np.flatnonzero(done))
        return self._obs.copy(), self._state.copy(), self._avail.copy(), self._reward.astype(np.float32), done, info

    def observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Observations, state and availability masks of the battles as they stand now."""
        self._observe(self._all_envs)
        return self._obs.copy(), self._state.copy(), self._avail.copy()

    def _observe(self, env_ids: np.ndarray) -> None:
        observe = core.observe_battles if len(env_ids) >= PARALLEL_MIN_ENVS else core.observe_battles_serial
        observe(
            self.units, self._stats, self._terrain_cells, self._unit_type_id, self.last_actions, env_ids, self.n_agents,
            self.n_actions, self.width, self.height, self.n_type_bits, self.ally_shield_bits,
            self.enemy_shield_bits, self.obs_last_action, self.obs_agent_id, self.state_last_action,
            self._obs, self._state, self._avail,
        )

    def _start_formation(self) -> np.ndarray:
        """Start offsets of every slot from its team's start point: a compact grid per team.

        The enemy grid is the ally grid turned half a circle, so mirrored teams face each other.
        """
        offsets = np.zeros((self.n_units, 2))
        for first, types, sign in ((0, self.unit_types[: self.n_agents], 1.0),
                                   (self.n_agents, self.unit_types[self.n_agents:], -1.0)):
            n = len(types)
            cols = int(np.ceil(np.sqrt(n)))
            spacing = max(t.size for t in types) + 0.1
            rows = int(np.ceil(n / cols))
            for k in range(n):
                row, col = divmod(k, cols)
                offsets[first + k] = sign * np.array([(row - (rows - 1) / 2), (col - (cols - 1) / 2)]) * spacing
        return offsets

    def _reset_battles(self, env_ids: np.ndarray) -> None:
        n, sc = len(env_ids), self.scenario
        team_start = np.where(np.arange(self.n_units)[:, None] < self.n_agents, sc.ally_start, sc.enemy_start)
        j = self.start_jitter
        team_shift = self._rng.uniform(-j, j, size=(n, 2, 2))  # [battle, team, xy]
        unit_shift = self._rng.uniform(-j / 4, j / 4, size=(n, self.n_units, 2))
        is_enemy = (np.arange(self.n_units) >= self.n_agents).astype(int)
        pos = team_start + self._formation + team_shift[:, is_enemy] + unit_shift
        radius = self._stats[:, core.RADIUS]
        u = self.units
        u[env_ids] = 0.0
        pos[..., 0] = np.clip(pos[..., 0], radius, self.width - radius)
        pos[..., 1] = np.clip(pos[..., 1], radius, self.height - radius)
        if self.has_terrain:
            pos = self._clear_of_terrain(pos, team_start)
        u[env_ids, :, core.X] = pos[..., 0]
        u[env_ids, :, core.Y] = pos[..., 1]
        u[env_ids, :, core.HP] = self._stats[:, core.HP_MAX]
        u[env_ids, :, core.SHIELD] = self._stats[:, core.SHIELD_MAX]
        u[env_ids, :, core.ENERGY] = [t.energy_start for t in self.unit_types]
        self.orders[env_ids] = -1
        self.orders[env_ids, :, core.ORDER] = core.IDLE
        self.steps[env_ids] = 0
        self.last_actions[env_ids] = -1  # SMAC starts an episode with all-zero last actions
        self._finished[env_ids] = False
        self._observe(env_ids.astype(np.int64))
        self.reset_count += n

    def _clear_of_terrain(self, pos: np.ndarray, team_start: np.ndarray) -> np.ndarray:
        """Start positions [n, U, 2] with every ground unit that would stand on unpathable cells
        moved along the line to its team's start point (pathable) until it stands clear."""
        radius = self._stats[:, core.RADIUS]
        ground = self._stats[:, core.AIR] == 0
        for fraction in np.linspace(1.0, 0.0, 21):
            blocked = np.argwhere(ground & ~self._fits(pos, radius))
            if len(blocked) == 0:  # (most resets: the first check)
                break
            candidate = team_start + (pos - team_start) * fraction
            for e, u in blocked:
                if self._fits(candidate[e, u][None, None], radius[u:u + 1])[0, 0]:
                    pos[e, u] = candidate[e, u]
        return pos

    def _fits(self, pos: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """Whether ground units of these radii [U] can stand at positions [n, U, 2]: bool [n, U]."""
        return core.units_fit(self.pathable, np.ascontiguousarray(pos, dtype=np.float64), radius)

    # ------------------------------------------------------------------ actions
    def action_name(self, action: int, agent: int = 0) -> str:
        """A readable name for ``action`` of ``agent`` ("attack enemy 2", "heal ally 0", ...)."""
        names = ["no-op", "stop", "move north", "move south", "move east", "move west"]
        if 0 <= action < len(names):
            return names[action]
        k = action - core.N_NON_TARGET_ACTIONS
        return f"heal ally {k}" if self.unit_types[agent].is_healer else f"attack enemy {k}"

    def _check_actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions)
        expected = (self.num_envs, self.n_agents)
        if actions.shape != expected:
            raise ValueError(f"actions must have shape (num_envs, n_agents) = {expected}, got {actions.shape}")
        if actions.dtype == bool or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be integers, got dtype {actions.dtype}")
        actions = actions.astype(np.int64)
        out_of_range = (actions < 0) | (actions >= self.n_actions)
        if out_of_range.any():
            e, i = np.argwhere(out_of_range)[0]
            raise ValueError(f"env {e}, agent {i}: action {actions[e, i]} is out of range; "
                             f"actions are 0..{self.n_actions - 1}")
        ok = np.take_along_axis(self._avail, actions[..., None], axis=2)[..., 0]
        if not ok.all():
            if self.invalid_action == "raise":
                e, i = np.argwhere(~ok)[0]
                allowed = [f"{a} ({self.action_name(a, i)})" for a in np.flatnonzero(self._avail[e, i])]
                raise ValueError(f"env {e}, agent {i}: action {actions[e, i]} ({self.action_name(actions[e, i], i)}) "
                                 f"is not available; available: {', '.join(allowed)}")
            dead = self._avail[:, :, core.NO_OP]
            actions = np.where(ok, actions, np.where(dead, core.NO_OP, core.STOP))
        return actions

    # ------------------------------------------------------------------ hand-built situations
    def set_unit(self, env_index: int, unit: int, **figures: float) -> None:
        """Set a unit's figures directly, for hand-built situations and tests.

        ``unit`` is a slot (agents ``0..N-1``, then enemies); ``figures`` are any of ``x``,
        ``y``, ``hp``, ``shield``, ``energy``, ``cooldown`` (in game seconds, as the kernels count
        time: see ``envs.combat.clock``). Call ``observe()`` afterwards for fresh observations and masks.
        """
        fields = {"x": core.X, "y": core.Y, "hp": core.HP, "shield": core.SHIELD, "energy": core.ENERGY,
                  "cooldown": core.COOLDOWN}
        for name, value in figures.items():
            if name not in fields:
                raise ValueError(f"unknown unit figure {name!r}; known: {', '.join(fields)}")
            self.units[env_index, unit, fields[name]] = value

    # ------------------------------------------------------------------ rendering
    def snapshot(self, env_index: int = 0) -> dict[str, np.ndarray]:
        """The figures of one battle's units, for rendering and inspection."""
        u = self.units[env_index]
        return {
            "x": u[:, core.X].copy(), "y": u[:, core.Y].copy(),
            "hp": u[:, core.HP].copy(), "shield": u[:, core.SHIELD].copy(),
            "hp_max": self._stats[:, core.HP_MAX].copy(), "shield_max": self._stats[:, core.SHIELD_MAX].copy(),
            "radius": self._stats[:, core.RADIUS].copy(),
            "is_ally": np.arange(self.n_units) < self.n_agents,
            "fired_at": self.orders[env_index, :, core.FIRED].copy(),
            "healer": self._stats[:, core.HEALER] > 0,
            "step": np.array(self.steps[env_index]),
        }

    def render(self, env_index: int = 0, comm_pairs: np.ndarray | None = None) -> np.ndarray | None:
        """An RGB frame (H + caption, W, 3) uint8 of one battle, if ``render_mode="rgb_array"``.

        ``comm_pairs`` (bool [N, N], [i, j] = "j's message reached i") draws the agents that
        communicate as dashed lines.
        """
        if self.render_mode is None:
            return None
        from envs.combat.render import render_battle

        return render_battle(self.snapshot(env_index), [t.name for t in self.unit_types],
                             (self.width, self.height), comm_pairs=comm_pairs,
                             pathable=self.pathable if self.has_terrain else None)

    def close(self) -> None:
        """Nothing to release; present for interface symmetry with other envs."""
