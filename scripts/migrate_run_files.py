"""Convert the run files of an older vbc.py to today's formats, once:

    python scripts/migrate_run_files.py results/              # every run folder below a folder
    python scripts/migrate_run_files.py RUN_FOLDER/model.pt   # one file

checkpoint.pt and model.pt of formats 1-4 become format 5 with their battles unchanged: the combat
defaults they ran under are written into their env options (format 1 had idle agents stand,
SMAClite's rule, where the default since is StarCraft II's ``auto_acquire``; formats 1 and 2 had
open maps, where the default since is the map's terrain; formats 1-4 had SMAClite's clock, where the
default since is StarCraft II's ``clock``). Files of battles whose units differ between the sets of
unit figures, of any format, that name no set ran the ladder's and get ``"unit_figures": "ladder"``
(the default since was "smac", then "liberty"; vbc.py has named the set in such runs since, so their
args.json is judged alone). Of those, files with hydralisks (6h_vs_8z) written before the retired
``game_version`` option, or naming its "4.10", had 90-hp hydralisks and get ``"unit_overrides":
{"hydralisk": {"hp": 90}}``; the option itself leaves their files. Files of 6h_vs_8z that name no
layout ran the open map and get ``"layout": "open"``. A checkpoint that held its replay buffer moves
it into replay/ beside it. args.json of a combat run gets the clock too (the runs' names in
eval/runs.py come from it), unless its folder holds a checkpoint.pt or model.pt of today's format: a
folder without either (runs kept without their models) is taken to be of before the clock, so
convert only folders of older runs. metrics.csv files without the columns of ``vbc.METRIC_FIELDS``
(train_win_rate and train_return came later) get them, as nan. Current files are left as they are;
every change is printed. Files load without pickle: tensors, plain values and, for the oldest
checkpoints, numpy arrays, nothing that could run code.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
import vbc  # noqa: E402
from envs.combat import get_scenario  # noqa: E402

# What torch.load may build besides tensors and plain values: numpy arrays, which the replay
# buffers of the oldest checkpoints hold (torch's documented allowlist for them; no code runs).
NUMPY_GLOBALS = [np._core.multiarray._reconstruct, np.ndarray, np.dtype,
                 *[type(np.dtype(t)) for t in (np.float32, np.float64, np.int64, np.int32, np.bool_, np.uint8)]]


def load_old_file(path: str) -> object:
    """vbc.load_without_pickle (its clear errors included), numpy arrays allowed besides."""
    with torch.serialization.safe_globals(NUMPY_GLOBALS):
        return vbc.load_without_pickle(path)


MODEL_FILES = ("checkpoint.pt", "model.pt")
SMACLITE_CLOCK = "smaclite"  # the clock of every combat battle before format 5
LADDER_FIGURES = "ladder"  # the unit figures of every battle before SMAC's became the default
OPEN_LAYOUT = "open"  # 6h_vs_8z's layout before SMAC's became the default
HYDRALISK_90_HP = {"hp": 90}  # 6h_vs_8z's hydralisks before the game_version option, and under its "4.10"


def upgraded_env_kwargs(payload: dict) -> str:
    """The run's env options with the combat defaults of its format written in."""
    options = vbc.parse_env_kwargs(payload["args"].get("env_kwargs", "{}"))
    if payload["format"] == 1 and payload["env"] in envs.combat_names():
        options.setdefault("auto_acquire", False)
    if payload["format"] <= 2 and payload["env"] in envs.terrain_names():
        options.setdefault("terrain", False)
    if payload["format"] <= 4 and payload["env"] in envs.combat_names():
        options.setdefault("clock", SMACLITE_CLOCK)
    return json.dumps(with_recorded_options(payload["env"], options))


def with_recorded_options(env: str, options: dict) -> dict:
    """``options`` with what a battle of ``env`` ran under where it names no value of an option that
    vbc.py records in every run it matters to (``vbc.RECORDED_OPTIONS``): the ladder's unit figures,
    6h_vs_8z's open layout; and without the retired ``game_version``."""
    options = dict(options)
    game_version = options.pop("game_version", None)
    if env in envs.unit_figures_names():
        if game_version is None and "unit_figures" not in options:
            game_version = "4.10"  # from before game_version, which was named in every run with hydralisks
        if game_version == "4.10" and "hydralisk" in get_scenario(env).unit_names:
            overrides = options.get("unit_overrides") or {}
            hydralisk = {**HYDRALISK_90_HP, **overrides.get("hydralisk", {})}
            options["unit_overrides"] = {**overrides, "hydralisk": hydralisk}
        options.setdefault("unit_figures", LADDER_FIGURES)
    if env in envs.layout_names():
        options.setdefault("layout", OPEN_LAYOUT)
    return options


def migrate_checkpoint(path: str) -> str | None:
    """A checkpoint.pt or model.pt of today's format and options (in place); what changed, or None
    if it was current."""
    payload = load_old_file(path)
    if not isinstance(payload, dict) or payload.get("format") not in range(1, vbc.CHECKPOINT_FORMAT + 1):
        raise ValueError(f"{path!r} is not a checkpoint.pt or model.pt of vbc.py")
    old_format, env_kwargs = payload["format"], upgraded_env_kwargs(payload)
    current = old_format == vbc.CHECKPOINT_FORMAT
    if current and json.loads(env_kwargs) == vbc.parse_env_kwargs(payload["args"]["env_kwargs"]):
        return None
    payload["args"] = {**payload["args"], "env_kwargs": env_kwargs}
    if current:  # only the env options change
        vbc.save_atomically(payload, path)
        return f"env options {env_kwargs}"
    change = f"format {old_format} -> {vbc.CHECKPOINT_FORMAT}, env options {env_kwargs}"
    replay_folder = os.path.join(os.path.dirname(path), "replay")
    old_buffer = payload.get("buffer")
    if old_buffer is not None and "episodes" in old_buffer:  # the buffer itself, not its replay files
        episodes = [{k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in ep.items()}
                    for ep in old_buffer["episodes"]]
        buffer = vbc.EpisodeBuffer(payload["args"]["buffer_size"])
        # Slots as they were (sampling picks by slot, so a resumed run stays exact): a full buffer's
        # oldest episode is in the slot the next one takes.
        buffer.episodes, buffer.next_slot = episodes, old_buffer["next_slot"]
        full = len(episodes) == buffer.capacity
        buffer.added = buffer.capacity + buffer.next_slot if full else len(episodes)
        payload["buffer"] = buffer.save(replay_folder)
        change += f", {len(episodes)} replay episodes into {replay_folder}"
    if "progress" in payload:  # a checkpoint: the counter of episodes since the last gradient step came later
        payload["progress"].setdefault("episodes_since_train", 0)
    payload["format"] = vbc.CHECKPOINT_FORMAT
    vbc.save_atomically(payload, path)
    return change


def holds_current_model(folder: str) -> bool:
    """Whether a run folder holds a checkpoint.pt or model.pt of today's format (a run made since)."""
    paths = [os.path.join(folder, name) for name in MODEL_FILES]
    return any(os.path.isfile(p) and load_old_file(p).get("format") == vbc.CHECKPOINT_FORMAT for p in paths)


def migrate_args(path: str) -> str | None:
    """A combat run's args.json with the clock, unit figures and layout it ran under in its env options (in
    place, as vbc.py writes it); what changed, or None where there is nothing to write: not a battle,
    or both named already or not needed (a clock for a run of today's format)."""
    with open(path) as f:
        args = json.load(f)
    if not isinstance(args, dict) or "env" not in args:
        raise ValueError(f"{path!r} is not the args.json of a vbc.py run")
    if args["env"] not in envs.combat_names():
        return None
    old_options = vbc.parse_env_kwargs(args.get("env_kwargs") or "{}")
    options = with_recorded_options(args["env"], old_options)
    # test_episodes came with format 5: a run that has it ran under its clock option as written,
    # even where its folder keeps no model file (as results/ keeps most seeds).
    if not ("clock" in options or "test_episodes" in args or holds_current_model(os.path.dirname(path))):
        options = {**options, "clock": SMACLITE_CLOCK}
    if options == old_options:
        return None
    args["env_kwargs"] = json.dumps(options)
    with open(path + ".tmp", "w") as f:
        json.dump(args, f, indent=2)
    os.replace(path + ".tmp", path)
    return f"env options {args['env_kwargs']}"


def migrate_metrics(path: str) -> str | None:
    """metrics.csv with every column of METRIC_FIELDS (missing ones nan), in place; what changed or None."""
    with open(path, newline="") as f:
        header, *rows = list(csv.reader(f))
    fields = vbc.METRIC_FIELDS + [k for k in header if k not in vbc.METRIC_FIELDS]
    if fields == header:
        return None
    by_name = [dict(zip(header, r, strict=True)) for r in rows if len(r) == len(header)]
    with open(path + ".tmp", "w", newline="") as f:
        csv.writer(f).writerows([fields, *[[row.get(k, "nan") for k in fields] for row in by_name]])
    os.replace(path + ".tmp", path)
    return f"columns {', '.join(k for k in fields if k not in header)} added (nan)"


def run_files(paths: list[str]) -> list[str]:
    """The args.json, checkpoint.pt, model.pt and metrics.csv files named or found below the folders
    named, a named model file's args.json with it; each folder's args.json comes first, so that it
    is judged by the model files the folder held before this conversion."""
    found = []
    for path in paths:
        if os.path.isfile(path):
            beside = os.path.join(os.path.dirname(path), "args.json")
            found += [beside] if os.path.basename(path) in MODEL_FILES and os.path.isfile(beside) else []
            found.append(path)
        elif os.path.isdir(path):
            for folder, _, names in sorted(os.walk(path)):
                found += [os.path.join(folder, n) for n in sorted(names) if n in ("args.json", *MODEL_FILES,
                                                                                  "metrics.csv")]
        else:
            raise SystemExit(f"error: {path!r} is neither a file nor a folder")
    return list(dict.fromkeys(found))  # once each, in order


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("paths", nargs="+", help="run files, or folders to search for run folders")
    files = run_files(parser.parse_args().paths)
    changed = 0
    for path in files:
        try:
            name = os.path.basename(path)
            change = (migrate_args(path) if name == "args.json" else migrate_metrics(path) if name.endswith(".csv")
                      else migrate_checkpoint(path))
        except (ValueError, OSError, RuntimeError) as error:
            raise SystemExit(f"error: {path}: {error}") from None
        if change:
            changed += 1
            print(f"{path}: {change}")
    print(f"{changed} of {len(files)} run files converted")


if __name__ == "__main__":
    main()
