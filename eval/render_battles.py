"""Pictures of a trained team in battle with who talks drawn in, like the paper's Figure 3b-f.

    python eval/render_battles.py --model results/grid/runs/3s_vs_4z__vbc_vdn__1__*/model.pt \
        --out figures/battle_3s_vs_4z

Plays one greedy test battle of a combat scenario (communicating as the model's method does at
execution) and writes ``<out>.gif`` (every step) and ``<out>.png`` (a strip of ``--panels``
steps spread over the battle). Each frame shows the battle after step t, with a dashed orange
line between the agents that exchanged a message to choose step t's actions
(envs/combat/render.py draws the rest: health and shield bars, attacks, heals).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Literal

import numpy as np
import tyro
from PIL import Image, ImageDraw

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
import vbc  # noqa: E402
from envs.combat import CombatEnv  # noqa: E402
from eval.runs import label, load_learner  # noqa: E402
from wrappers.comm_counter import CommCounter  # noqa: E402


@dataclass
class RenderArgs:
    """Render one test battle of a trained model, with its communication, as a GIF and a strip."""

    model: str
    """model.pt or checkpoint.pt of a run on a combat scenario"""
    out: str = "figures/battle"
    """output path without extension (.gif and .png are written)"""
    seed: int = 12345
    """seed of the battle"""
    panels: int = 5
    """frames in the PNG strip"""
    fps: int = 4
    """GIF frames per second (an agent step is 0.357 s of Faster time, 0.5 s under SMAClite's clock)"""
    crop: bool = True
    """cut the frames to the part of the map the battle used (plus a margin), like the paper's close-ups"""
    thresholds: Literal["own", "calibrated"] = "own"
    """VBC at its run's own thresholds or at those eval/calibrate.py's paper rule chose (calibration.json)"""


def play_battle(path: str, seed: int, crop: bool = True,
                thresholds: str = "own") -> tuple[list[np.ndarray], list[int], dict[str, float], vbc.Learner]:
    """The frames of one test battle, the talking pairs g_t of each step, the battle's result and
    the model."""
    learner, run_args = load_learner(path, thresholds)
    scenario = envs.canonical_name(run_args.env)
    if scenario in envs.OTHER_ENVS or ":" in scenario:
        raise ValueError(f"{path!r} was trained on {scenario!r}; only combat scenarios can be rendered "
                         f"({', '.join(envs.combat_names())})")
    battle: CombatEnv = envs.make(scenario, num_envs=1, seed=seed, render_mode="rgb_array", autoreset=False,
                                  **vbc.parse_env_kwargs(run_args.env_kwargs))
    env = CommCounter(battle, seed=seed)
    frames, talking, positions = [], [], []

    def record(info: dict, active: np.ndarray) -> None:
        if active[0]:
            frames.append(battle.render(0, comm_pairs=info["comm_sent"][0]))
            talking.append(int(info["comm_pairs"][0]))
            snapshot = battle.snapshot(0)
            positions.append(np.stack([snapshot["x"], snapshot["y"]], axis=1))

    result = vbc.evaluate(learner, env, 1, seed=seed, on_step=record)
    if crop:
        frames = crop_to_battle(frames, np.concatenate(positions), battle.height)
    return frames, talking, result, learner


def crop_to_battle(frames: list[np.ndarray], xy: np.ndarray, map_height: float, margin: float = 3.0,
                   pixels_per_unit: int = 20) -> list[np.ndarray]:
    """The frames cut to the box around every unit position ``xy`` [K, 2] seen (map units) plus
    ``margin``; the caption strip under the map is kept (its left part, where the text is)."""
    map_rows = int(round(map_height * pixels_per_unit))
    width = frames[0].shape[1]
    x0, y0 = np.maximum(xy.min(axis=0) - margin, 0.0)
    x1, y1 = xy.max(axis=0) + margin
    cols = slice(int(x0 * pixels_per_unit), min(int(np.ceil(x1 * pixels_per_unit)), width))
    rows = slice(max(int(map_rows - y1 * pixels_per_unit), 0), min(int(np.ceil(map_rows - y0 * pixels_per_unit)),
                                                                    map_rows))
    cut = []
    for frame in frames:
        board = frame[rows, cols]
        caption = frame[map_rows:, : board.shape[1]]
        cut.append(np.ascontiguousarray(np.concatenate([board, caption], axis=0)))
    return cut


def strip(frames: list[np.ndarray], talking: list[int], panels: int, n_agents: int) -> np.ndarray:
    """``panels`` frames spread evenly over the battle side by side, each titled with its step and g_t."""
    picks = np.unique(np.linspace(0, len(frames) - 1, min(panels, len(frames))).round().astype(int))
    title_height = 22
    tiles = []
    for i in picks:
        tile = Image.new("RGB", (frames[i].shape[1], frames[i].shape[0] + title_height), (255, 255, 255))
        tile.paste(Image.fromarray(frames[i]), (0, title_height))
        ImageDraw.Draw(tile).text((6, 4), f"step {i + 1}: {talking[i]} of {n_agents * (n_agents - 1)} pairs talk",
                                  fill=(0, 0, 0))
        tiles.append(np.asarray(tile))
    gap = np.full((tiles[0].shape[0], 6, 3), 255, dtype=np.uint8)
    return np.concatenate([part for tile in tiles for part in (tile, gap)][:-1], axis=1)


def render(args: RenderArgs) -> dict[str, float]:
    if args.panels < 1 or args.fps < 1:
        raise ValueError("--panels and --fps must be >= 1")
    frames, talking, result, learner = play_battle(args.model, args.seed, args.crop, args.thresholds)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(args.out + ".gif", save_all=True, append_images=images[1:], duration=1000 // args.fps, loop=0)
    Image.fromarray(strip(frames, talking, args.panels, learner.n_agents)).save(args.out + ".png")
    return {**result, "steps": len(frames), "method": label(learner.args.exp_name)}


def main() -> None:
    args = tyro.cli(RenderArgs)
    try:
        result = render(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    print(f"{result['method']}: {'won' if result['win_rate'] else 'lost'} in {result['steps']} steps, "
          f"beta {result['beta']:.3f}; wrote {args.out}.gif and {args.out}.png")


if __name__ == "__main__":
    main()
