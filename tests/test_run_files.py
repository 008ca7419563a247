"""Run files: model files that could run code are refused everywhere they are read, and the
one-time migration of files written by an older vbc.py (scripts/migrate_run_files.py)."""

import csv
import dataclasses
import json
import os
import sys

import numpy as np
import pytest
import torch

import envs
import vbc
from tests.test_vbc import assert_same_buffers, episode, short_run

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
import migrate_run_files as migrate  # noqa: E402


class RunsCode:
    """Pickles as a call of os.system: what a crafted model file can do when unpickled."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.fixture(scope="module")
def signal_model(tmp_path_factory) -> str:
    run_dir = vbc.train(vbc.Args(env="signal", total_timesteps=200, eval_interval=100, eval_episodes=4, num_envs=2,
                                 batch_size=2, train_every_episodes=1, run_dir=str(tmp_path_factory.mktemp("run"))))
    return os.path.join(run_dir, "model.pt")


def crafted(path: str, marker: str, like: str) -> str:
    """A model file like ``like`` whose networks' weights are an object that runs a command."""
    payload = torch.load(like, weights_only=True)
    torch.save({**payload, "agent": RunsCode(marker)}, path)
    return path


def test_a_model_file_that_would_run_code_is_refused_everywhere_and_its_code_never_runs(tmp_path, signal_model,
                                                                                      monkeypatch):
    from eval import evaluate, plot_beta_episode, predator_prey_match, render_battles, tradeoff

    marker = str(tmp_path / "the_code_ran")
    evil = crafted(str(tmp_path / "model.pt"), marker, signal_model)
    refused = "refused: it holds Python objects that only pickle can load"
    with pytest.raises(ValueError, match=refused):
        vbc.train(vbc.Args(env="signal", resume=evil, run_dir=str(tmp_path)))
    with pytest.raises(ValueError, match=refused):
        evaluate.evaluate_settings(evaluate.EvalArgs(checkpoint=evil, episodes=2))
    with pytest.raises(ValueError, match=refused):  # predator-prey's opponent, named in --env-kwargs
        vbc.make_env("predator_prey", 1, 0, {"opponent": evil})
    scripts = [(evaluate, ["--checkpoint", evil]), (tradeoff, ["--checkpoint", evil]),
               (plot_beta_episode, ["--models", evil]), (render_battles, ["--model", evil]),
               (predator_prey_match, ["--predators", evil]), (predator_prey_match, ["--prey", evil])]
    for script, argv in scripts:
        monkeypatch.setattr(sys, "argv", [script.__file__, *argv, *(["--out", str(tmp_path / "out")]
                                                                    if script in (tradeoff, plot_beta_episode,
                                                                                  render_battles) else [])])
        with pytest.raises(SystemExit, match=refused):
            script.main()
    assert not os.path.exists(marker)
    torch.load(evil, weights_only=False)  # the file is what it claims: unpickled, its command runs
    assert os.path.exists(marker)


def test_an_older_file_names_the_migration_and_the_migration_keeps_its_battles(tmp_path):
    run_dir = short_run(tmp_path, total_timesteps=200)
    checkpoint = os.path.join(run_dir, "checkpoint.pt")
    payload = torch.load(checkpoint, weights_only=True)
    old_progress = {k: v for k, v in payload["progress"].items() if k != "episodes_since_train"}
    # Format 1: combat battles then had idle agents stand (SMAClite's rule) on open maps.
    torch.save({**payload, "format": 1, "args": {**payload["args"], "env_kwargs": "{}"}, "progress": old_progress},
               checkpoint)
    with pytest.raises(ValueError, match=r"older vbc.py \(format 1\); convert it once: "
                                         r"python scripts/migrate_run_files.py .*checkpoint.pt"):
        vbc.train(vbc.Args(resume=checkpoint, total_timesteps=400))
    assert migrate.run_files([run_dir]) == [os.path.join(run_dir, n) for n in ("args.json", "checkpoint.pt",
                                                                                "metrics.csv", "model.pt")]
    assert "format 1 -> 5" in migrate.migrate_checkpoint(checkpoint)
    assert migrate.migrate_checkpoint(checkpoint) is None  # once is enough
    migrated = vbc.load_checkpoint(checkpoint)
    old_rules = {"auto_acquire": False, "clock": "smaclite"}  # 3m is an open map: nothing about terrain
    assert json.loads(migrated["args"]["env_kwargs"]) == old_rules
    assert migrated["progress"]["episodes_since_train"] == 0
    vbc.train(vbc.Args(resume=checkpoint, total_timesteps=400))  # goes on under the rules it ran with
    assert json.loads(json.load(open(os.path.join(run_dir, "args.json")))["env_kwargs"]) == old_rules


@pytest.mark.parametrize("env, old_format, env_kwargs, expected", [
    # Formats 1 and 2 had open maps, 1-4 SMAClite's clock, and every format before SMAC's unit figures
    # the ladder's (stalkers: 2s3z's figures differ between the sets, 3m's marines do not).
    ("2s3z", 2, "{}", {"terrain": False, "clock": "smaclite", "unit_figures": "ladder"}),
    ("2s3z", 1, "{}", {"auto_acquire": False, "terrain": False, "clock": "smaclite", "unit_figures": "ladder"}),
    ("3m", 2, "{}", {"clock": "smaclite"}),  # an open map anyway: nothing said about terrain
    ("2s3z", 2, '{"terrain": true}', {"terrain": True, "clock": "smaclite", "unit_figures": "ladder"}),  # kept
    ("6z_vs_24zerg", 4, '{"auto_acquire": true, "terrain": false}',
     {"auto_acquire": True, "terrain": False, "clock": "smaclite"}),
    ("signal", 4, "{}", {})])  # not a battle
def test_migrated_env_options_are_the_defaults_the_file_ran_under(tmp_path, signal_model, env, old_format,
                                                                  env_kwargs, expected):
    payload = torch.load(signal_model, weights_only=True)
    path = str(tmp_path / "model.pt")
    torch.save({**payload, "env": env, "format": old_format, "args": {**payload["args"], "env": env,
                                                                      "env_kwargs": env_kwargs}}, path)
    migrate.migrate_checkpoint(path)
    assert json.loads(vbc.load_checkpoint(path)["args"]["env_kwargs"]) == expected


def write_args(folder: str, env: str, env_kwargs: str, today: bool = False) -> str:
    """A run's args.json as vbc.py writes it: today's, or one of before format 5 (no test_episodes)."""
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "args.json")
    args = dataclasses.asdict(vbc.Args(env=env, env_kwargs=env_kwargs, exp_name="vbc_vdn"))
    if not today:
        del args["test_episodes"]
    with open(path, "w") as f:
        json.dump(args, f, indent=2)
    with open(os.path.join(folder, "metrics.csv"), "w", newline="") as f:
        csv.writer(f).writerows([vbc.METRIC_FIELDS, [0] * len(vbc.METRIC_FIELDS)])
    return path


def env_options(path: str) -> dict:
    return json.loads(json.load(open(path))["env_kwargs"])


def test_a_battles_args_json_gets_the_clock_it_ran_under_unless_its_run_is_of_today(tmp_path, signal_model,
                                                                                   monkeypatch):
    from eval.runs import read_run

    payload = torch.load(signal_model, weights_only=True)
    # A run kept without its models (as results/ keeps most seeds), and one with a format-4 model:
    # both from before the clock. A run of today's vbc.py (format 5) has StarCraft II's clock by default.
    without_models = write_args(str(tmp_path / "3m__vbc_vdn__2__0"), "3m", '{"auto_acquire": false}')
    old = write_args(str(tmp_path / "3m__vbc_vdn__1__0"), "3m", "{}")
    old_model = os.path.join(os.path.dirname(old), "model.pt")
    torch.save({**payload, "env": "3m", "format": 4, "args": {**payload["args"], "env": "3m", "env_kwargs": "{}"}},
               old_model)
    with pytest.raises(ValueError, match=r"older vbc.py \(format 4\); convert it once"):
        vbc.load_checkpoint(old_model)
    today = write_args(str(tmp_path / "3m__vbc_vdn__3__0"), "3m", "{}")
    torch.save({**payload, "env": "3m", "args": {**payload["args"], "env": "3m", "env_kwargs": "{}"}},
               os.path.join(os.path.dirname(today), "model.pt"))
    not_a_battle = write_args(str(tmp_path / "signal__vbc_vdn__1__0"), "signal", "{}")
    today_without_models = write_args(str(tmp_path / "3m__vbc_vdn__4__0"), "3m", "{}", today=True)
    before = {p: open(p).read() for p in (today, not_a_battle, today_without_models)}
    assert migrate.run_files([old_model]) == [old, old_model]  # a model file named alone brings its args.json
    monkeypatch.setattr(sys, "argv", ["migrate_run_files.py", str(tmp_path)])
    migrate.main()
    assert env_options(without_models) == {"auto_acquire": False, "clock": "smaclite"}
    assert env_options(old) == {"clock": "smaclite"}  # judged by its model before the model was converted
    assert json.loads(vbc.load_checkpoint(old_model)["args"]["env_kwargs"]) == {"clock": "smaclite"}
    assert {p: open(p).read() for p in before} == before
    assert read_run(os.path.dirname(old)).env == '3m[clock="smaclite"]'  # its own experiment, by name
    assert read_run(os.path.dirname(today)).env == "3m"
    assert envs.make("3m", **env_options(old)).clock.name == "smaclite"
    assert migrate.migrate_args(old) is None  # once is enough
    # Only the env options changed, in vbc.py's layout.
    rewritten = json.load(open(old))
    expected = {**dataclasses.asdict(vbc.Args(env="3m", exp_name="vbc_vdn")), "env_kwargs": '{"clock": "smaclite"}'}
    del expected["test_episodes"]
    assert rewritten == expected


def test_runs_from_before_smacs_unit_figures_get_the_ladders_and_new_ones_name_theirs(tmp_path, signal_model,
                                                                                      monkeypatch):
    from eval.runs import env_key as read_run_env
    from eval.runs import read_run

    # vbc.py names the set of unit figures of every run whose battle's units differ between the sets,
    # and the layout of every 6h_vs_8z run, the defaults included, so that its files keep their battle
    # when a default changes.
    smacs = {"unit_figures": "liberty", "layout": "smac"}
    assert json.loads(vbc.recorded_env_kwargs("6h_vs_8z", "{}")) == smacs
    given = '{"unit_figures": "ladder", "layout": "open"}'
    assert vbc.recorded_env_kwargs("6h_vs_8z", given) == given
    assert json.loads(vbc.recorded_env_kwargs("2s3z", '{"terrain": false}')) == {"terrain": False,
                                                                                 "unit_figures": "liberty"}
    assert vbc.recorded_env_kwargs("3m", "{}") == "{}"  # marines only: the same battle under every set
    assert vbc.recorded_env_kwargs("corridor", "{}") == "{}"  # zealots and zerglings, likewise
    resolved = vbc.resolve_args(vbc.Args(env="6h_vs_8z", comm="none"), n_agents=6)
    assert json.loads(resolved.env_kwargs) == smacs
    assert read_run_env("6h_vs_8z", resolved.env_kwargs) == "6h_vs_8z"  # the defaults: named as ever
    # A 6h_vs_8z run from before the game_version option (today's format, no options) had 90-hp
    # hydralisks and the open map; its model is refused until converted.
    payload = torch.load(signal_model, weights_only=True)
    oldest = write_args(str(tmp_path / "6h_vs_8z__qmix__1__0"), "6h_vs_8z", "{}", today=True)
    old_model = os.path.join(os.path.dirname(oldest), "model.pt")
    torch.save({**payload, "env": "6h_vs_8z", "args": {**payload["args"], "env": "6h_vs_8z", "env_kwargs": "{}"}},
               old_model)
    with pytest.raises(ValueError, match=r"before SMAC's unit figures and layouts became the defaults; "
                                         r"convert it once: python scripts/migrate_run_files.py"):
        vbc.load_checkpoint(old_model)
    oldest_without_model = write_args(str(tmp_path / "6h_vs_8z__qmix__2__0"), "6h_vs_8z", "{}", today=True)
    # Then the retired option's two values (the 80-hp hydralisk, the default, and 90), and a 2s3z run
    # of before the set was named.
    hp_80 = write_args(str(tmp_path / "6h_vs_8z__qmix__3__0"), "6h_vs_8z", '{"game_version": "4.6.2"}', today=True)
    hp_90 = write_args(str(tmp_path / "6h_vs_8z__qmix__4__0"), "6h_vs_8z",
                       '{"game_version": "4.10", "unit_figures": "ladder"}', today=True)
    stalkers = write_args(str(tmp_path / "2s3z__qmix__1__0"), "2s3z", "{}", today=True)
    new = write_args(str(tmp_path / "2s3z__qmix__2__0"), "2s3z", '{"unit_figures": "liberty"}', today=True)
    new_text = open(new).read()
    monkeypatch.setattr(sys, "argv", ["migrate_run_files.py", str(tmp_path)])
    migrate.main()
    ladder_90 = {"unit_figures": "ladder", "unit_overrides": {"hydralisk": {"hp": 90}}, "layout": "open"}
    for path in (oldest, oldest_without_model, hp_90):
        assert env_options(path) == ladder_90
        named = '6h_vs_8z[layout="open",unit_figures="ladder",unit_overrides={"hydralisk":{"hp":90}}]'  # one word
        assert read_run(os.path.dirname(path)).env == named
    assert json.loads(vbc.load_checkpoint(old_model)["args"]["env_kwargs"]) == ladder_90
    assert migrate.migrate_checkpoint(old_model) is None and migrate.migrate_args(oldest) is None
    assert env_options(hp_80) == {"unit_figures": "ladder", "layout": "open"}
    assert env_options(stalkers) == {"unit_figures": "ladder"}
    assert read_run(os.path.dirname(stalkers)).env == '2s3z[unit_figures="ladder"]'
    assert open(new).read() == new_text and read_run(os.path.dirname(new)).env == "2s3z"
    hydralisks = [t for t in envs.make("6h_vs_8z", **env_options(oldest)).unit_types if t.name == "hydralisk"]
    assert [(t.hp, t.hp_regen) for t in hydralisks] == [(90, 0.0)] * 6
    hydralisks = [t for t in envs.make("6h_vs_8z", **env_options(hp_80)).unit_types if t.name == "hydralisk"]
    assert [(t.hp, t.hp_regen) for t in hydralisks] == [(80, 0.0)] * 6
    assert envs.make("2s3z", **env_options(stalkers)).unit_types[0].damage == 13


def test_runs_under_smaclites_scan_range_are_named_by_it_only_where_it_changes_the_battle(tmp_path):
    from eval.run_experiments import RunnerArgs, plan
    from eval.runs import read_run

    # "smac" differs from the default "liberty" only in the stalker's and marauder's scan range: a
    # 2s3z, MMM or 3s_vs_4z run that names it is an experiment of its own, and the grid trains the
    # map again; a 6h_vs_8z one (hydralisks and zealots) is the same battle as today's.
    runs = tmp_path / "runs"
    for env in ("2s3z", "MMM", "3s_vs_4z", "6h_vs_8z"):
        folder = runs / f"{env}__vbc_vdn__1__0"
        write_args(str(folder), env, '{"unit_figures": "smac", "layout": "smac"}', today=True)
        with open(folder / "metrics.csv", "w", newline="") as f:  # finished: 100 env steps
            csv.writer(f).writerows([vbc.METRIC_FIELDS, [100] + [0] * (len(vbc.METRIC_FIELDS) - 1)])
    named = {read_run(str(runs / f"{env}__vbc_vdn__1__0")).env: env for env in ("2s3z", "MMM", "3s_vs_4z", "6h_vs_8z")}
    assert sorted(named) == ['2s3z[unit_figures="smac"]', '3s_vs_4z[unit_figures="smac"]', "6h_vs_8z",
                             'MMM[unit_figures="smac"]']
    assert envs.same_battle("6h_vs_8z", "unit_figures", "smac", "liberty")
    assert not envs.same_battle("2s3z", "unit_figures", "smac", "liberty")
    assert not envs.same_battle("6h_vs_8z", "unit_figures", "ladder", "liberty")  # the ladder's hydralisks
    grid = RunnerArgs(envs=("2s3z", "6h_vs_8z"), methods=("vbc_vdn",), seeds=1, total_timesteps=100, run_dir=str(runs))
    # 6h_vs_8z's run is this grid's and done; 2s3z's is another experiment, and a new run starts.
    assert [(job.env, job.status) for job in plan(grid)] == [("2s3z", "new"), ("6h_vs_8z", "done")]


@pytest.mark.parametrize("as_numpy", [False, True])  # format 3 kept tensors; older ones numpy arrays
def test_a_checkpoint_that_held_its_buffer_gets_replay_files_with_the_same_buffer(tmp_path, as_numpy):
    run_dir = short_run(tmp_path, total_timesteps=200, buffer_size=2)
    checkpoint = os.path.join(run_dir, "checkpoint.pt")
    buffer = vbc.EpisodeBuffer(capacity=2)
    for k, length in enumerate([2, 5, 3]):  # the third takes the oldest's slot
        buffer.add(episode(length, terminated=k == 1, value=k))
    held = [{k: v if as_numpy or not isinstance(v, np.ndarray) else torch.from_numpy(v) for k, v in ep.items()}
            for ep in buffer.episodes]
    payload = torch.load(checkpoint, weights_only=True)
    torch.save({**payload, "format": 3, "buffer": {"episodes": held, "next_slot": buffer.next_slot}}, checkpoint)
    for name in os.listdir(os.path.join(run_dir, "replay")):
        os.remove(os.path.join(run_dir, "replay", name))
    assert "2 replay episodes into" in migrate.migrate_checkpoint(checkpoint)
    restored = vbc.EpisodeBuffer(capacity=2)
    restored.load(os.path.join(run_dir, "replay"), vbc.load_checkpoint(checkpoint)["buffer"])
    assert_same_buffers(restored, buffer)
    restored.add(episode(1, terminated=True, value=9))  # the oldest (episode 1, in slot 1) goes first
    assert restored.episodes[1]["reward"].tolist() == [9.0]


def test_an_older_metrics_file_gains_the_newer_columns(tmp_path):
    path = str(tmp_path / "metrics.csv")
    old_fields = ["env_steps", "episodes", "win_rate", "return", "beta", "td_loss", "var_loss", "epsilon",
                  "wall_time", "steps_per_second", "distance"]  # vbc.py before train_*, and an env's own column
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([old_fields, [0, 0, 0.0, 1.0, 0.5, "nan", "nan", 1.0, 1.0, 0.0, 3.0],
                                 [200, 9, 0.5, 2.0, 0.4, 0.1, 0.01, 0.9, 2.0, 100.0, 2.5]])
    with pytest.raises(ValueError, match=r"columns of an older vbc.py; convert its run folder once: "
                                         r"python scripts/migrate_run_files.py"):
        vbc.restore_metrics(path, env_steps=200)
    assert migrate.migrate_metrics(path) == "columns train_win_rate, train_return added (nan)"
    assert migrate.migrate_metrics(path) is None
    rows = list(csv.DictReader(open(path)))
    assert list(rows[0]) == vbc.METRIC_FIELDS + ["distance"]
    assert [r["distance"] for r in rows] == ["3.0", "2.5"] and rows[1]["win_rate"] == "0.5"
    assert all(r["train_win_rate"] == r["train_return"] == "nan" for r in rows)
    vbc.restore_metrics(path, env_steps=200)
