"""The report's tools on run folders with known numbers: robustness to lost messages
(eval/robustness.py), rliable's aggregates over maps (eval/aggregate.py), training cost
(eval/cost.py) and the pooled threshold trade-off (eval/pareto.py)."""

import csv
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import vbc
from eval import aggregate, calibrate, cost, pareto, robustness
from eval.evaluate import EvalArgs, evaluate_settings
from eval.runs import METHODS, file_name, find_runs
from tests.test_calibrate import GRID, runs  # noqa: F401  (VBC+VDN and SchedNet on 3m, 2 seeds, 8 test battles)
from tests.test_figures import make_run, models  # noqa: F401  (3m VBC and FC models)
from tests.test_vbc import short_run

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ----------------------------------------------------------------------------- robustness


@pytest.fixture
def lossy_runs(runs, tmp_path):  # noqa: F811
    """A copy of the calibration tests' runs, so that each test starts with no robustness.json."""
    return shutil.copytree(runs, tmp_path / "runs", ignore=shutil.ignore_patterns("robustness.json",
                                                                               "calibration.*"))


def counting(monkeypatch) -> list:
    played = []
    evaluate = robustness.evaluate_settings
    monkeypatch.setattr(robustness, "evaluate_settings", lambda a: played.append(a) or evaluate(a))
    return played


def test_drop_0_is_the_final_test_and_a_rerun_plays_nothing(lossy_runs, monkeypatch):
    played = counting(monkeypatch)
    args = robustness.RobustnessArgs(runs=(str(lossy_runs),), drop_probs=(0.5,), episodes=8)
    rows, left_out = robustness.robustness(args)
    found = {r.path: r for r in find_runs(str(lossy_runs))}
    assert len(rows) == 4 and left_out == []
    # Drop 0 is each run's test.json (8 test battles at its own thresholds): only drop 0.5 is played.
    assert len(played) == 4 and all(a.drop_prob == 0.5 and a.seed == vbc.TEST_SEED for a in played)
    for row, run in zip(rows, found.values(), strict=True):
        assert (row["win_rate_drop_0"], row["beta_drop_0"]) == (run.test["win_rate"], run.test["beta"])
        assert row["thresholds"] == (robustness.OWN if run.method == "vbc_vdn" else "-")
        cached = json.load(open(os.path.join(run.path, "robustness.json")))["results"]
        assert [(e["drop_prob"], e["episodes"], e["model_env_steps"]) for e in cached] == [(0.5, 8, run.env_steps)]
    assert robustness.robustness(args) == (rows, []) and len(played) == 4  # cached: nothing played again
    # Another number of battles is other battles: drop 0 is played too.
    robustness.robustness(robustness.RobustnessArgs(runs=(str(lossy_runs),), drop_probs=(0.5,), episodes=4))
    assert sorted(a.drop_prob for a in played[4:]) == [0.0] * 4 + [0.5] * 4


def test_drop_0_played_gives_the_final_test(lossy_runs):
    for run in find_runs(str(lossy_runs)):
        played = robustness.play(run, robustness.setting_of(run), 0.0, 8, vbc.TEST_SEED)
        assert {k: played[k] for k in ("win_rate", "beta", "episode_length")} == \
            {k: run.test[k] for k in ("win_rate", "beta", "episode_length")}


def test_vbc_plays_at_its_calibrated_thresholds_and_the_table_says_so(lossy_runs, monkeypatch):
    calibrate.calibrate(calibrate.CalibrateArgs(runs=(str(lossy_runs),), **GRID))
    played = counting(monkeypatch)
    rows, _ = robustness.robustness(robustness.RobustnessArgs(runs=(str(lossy_runs),), drop_probs=(0.5,),
                                                              episodes=8))
    assert len(played) == 4  # drop 0 of VBC is the calibrated choice's test
    for row in rows:
        if row["method"] == "vbc_vdn":
            run = next(r for r in find_runs(str(lossy_runs)) if r.key == ("3m", "vbc_vdn", row["seed"]))
            choice = json.load(open(os.path.join(run.path, "calibration.json")))["choices"]["paper"]
            assert row["thresholds"] == robustness.CALIBRATED
            assert (row["delta1"], row["delta2"]) == (choice["delta1"], choice["delta2"])
            assert row["win_rate_drop_0"] == choice["test"]["win_rate"]
    table = robustness.summary(rows, (0.0, 0.5))
    vbc_row = next(r for r in table if r["method"] == "vbc_vdn")
    wins = [(r["win_rate_drop_0"], r["win_rate_drop_0.5"]) for r in rows if r["method"] == "vbc_vdn"]
    assert vbc_row["seeds"] == 2 and vbc_row["thresholds"] == robustness.CALIBRATED
    assert vbc_row["win_rate_drop_0"] == pytest.approx(np.mean([w[0] for w in wins]))
    assert vbc_row["loss_points_0.5"] == pytest.approx(100 * np.mean([w[0] - w[1] for w in wins]))
    text = robustness.markdown(table, (0.0, 0.5), robustness.RobustnessArgs(runs=("x",), episodes=8), [])
    assert "| 3m | VBC+VDN | 2 | calibrated (paper's rule) |" in text and "| 3m | SchedNet | 2 | - |" in text


def test_a_run_without_its_model_counts_by_its_cached_results_only(lossy_runs, tmp_path):
    args = robustness.RobustnessArgs(runs=(str(lossy_runs),), drop_probs=(0.5,), episodes=8)
    robustness.robustness(args)
    schednet = next(r for r in find_runs(str(lossy_runs)) if r.method == "schednet")
    os.remove(os.path.join(schednet.path, "model.pt"))  # as in a checkout: only seed 1's model is committed
    rows, left_out = robustness.robustness(args)
    assert len(rows) == 4 and left_out == []
    rows, left_out = robustness.robustness(robustness.RobustnessArgs(runs=(str(lossy_runs),), drop_probs=(0.2,),
                                                                     episodes=8))
    assert len(rows) == 3 and left_out == [f"3m SchedNet seed {schednet.seed}"]
    assert "Left out, with neither model.pt nor these results in robustness.json: 3m SchedNet" in \
        robustness.markdown(robustness.summary(rows, (0.0, 0.2)), (0.0, 0.2), args, left_out)


@pytest.mark.parametrize("overrides, message", [
    ({"methods": ("vdn",)}, "--methods takes methods that talk: vbc_vdn, vbc_qmix, fc, schednet; got vdn"),
    ({"drop_probs": (0.0,)}, r"probabilities in \(0, 1\]"),
    ({"drop_probs": (1.5,)}, r"probabilities in \(0, 1\]"),
    ({"episodes": 1}, "--episodes must be >= 2"),
    ({"envs": ("2s3z",)}, "no runs of vbc_vdn, vbc_qmix, fc, schednet under"),
])
def test_bad_robustness_requests_are_clear_errors(lossy_runs, overrides, message):
    with pytest.raises(ValueError, match=message):
        robustness.robustness(robustness.RobustnessArgs(runs=(str(lossy_runs),), **overrides))


def test_every_protocol_loses_its_messages_alike(lossy_runs, models):  # noqa: F811
    # With every message lost, each model plays as it does silent (local Q values only), whether its
    # messages were VBC replies (all asked, all replying) or FC and SchedNet broadcasts; beta still counts them.
    checkpoints = {r.method: r.file("model.pt") for r in find_runs(str(lossy_runs)) if r.seed == 1}
    cases = [(checkpoints["vbc_vdn"], {"delta1": (math.inf,), "delta2": (-math.inf,)}),
             (checkpoints["schednet"], {}), (models["full"], {})]
    for checkpoint, thresholds in cases:
        lost = evaluate_settings(EvalArgs(checkpoint=checkpoint, episodes=8, drop_prob=1.0, **thresholds))[0]
        silent = evaluate_settings(EvalArgs(checkpoint=checkpoint, episodes=8, comm="none"))[0]
        assert {k: lost[k] for k in ("win_rate", "return", "episode_length")} == \
            {k: silent[k] for k in ("win_rate", "return", "episode_length")}
        assert lost["beta"] > 0.0 == silent["beta"]


# ----------------------------------------------------------------------------- aggregates over maps

def test_iqm_and_probability_of_improvement_are_rliables():
    from rliable import metrics

    scores = np.array([[0.1, 0.8, 0.3, 0.4], [0.5, 0.6, 0.7, 0.2]])
    # Eight scores, a quarter (2) cut at each end: the mean of 0.3, 0.4, 0.5, 0.6.
    assert aggregate.iqm(scores) == pytest.approx(0.45) == metrics.aggregate_iqm(scores)
    curve = np.stack([scores, 2 * scores], axis=-1)
    assert aggregate.iqm_curve(curve) == pytest.approx([0.45, 0.9])
    rng = np.random.default_rng(0)
    for _ in range(20):  # ties included: scores drawn from a few values
        x, y = rng.integers(0, 4, (3, 5)) / 4, rng.integers(0, 4, (4, 5)) / 4
        assert aggregate.probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))
    assert aggregate.probability_of_improvement(scores, scores) == 0.5


# Final-test win rates per method, 3 seeds, on two maps with budgets of their own.
MAP_WINS = {"vbc_vdn": [0.9, 0.8, 0.7], "vbc_qmix": [0.6, 0.7, 0.8], "fc": [0.9, 0.8, 0.7], "vdn": [0.1, 0.2, 0.3],
            "qmix": [0.2, 0.3, 0.4], "schednet": [0.4, 0.5, 0.6]}
BUDGETS = {"3m": 100, "2s3z": 1000}


@pytest.fixture
def map_grid(tmp_path):
    root = tmp_path / "runs"
    for env, budget in BUDGETS.items():
        for method, wins in MAP_WINS.items():
            for seed, win in enumerate(wins, start=1):
                # The evaluations climb linearly to the final test's win rate over the map's budget.
                make_run(root, env, method, seed, [0, budget // 2, budget], {"win_rate": [0.0, win / 2, win]},
                         test={"win_rate": win, "beta": 0.0})
    make_run(root, "3m", "vdn", 4, [0, 50, 100], {"win_rate": [0.0, 0.5, 1.0]}, test={"win_rate": 1.0, "beta": 0.0})
    make_run(root, "MMM", "vbc_vdn", 1, [0, 10], {"win_rate": [0.0, 0.5]}, test={"win_rate": 0.5, "beta": 0.0})
    return root


def test_aggregates_over_maps_with_the_smallest_common_seed_count(map_grid):
    result = aggregate.aggregate(aggregate.AggregateArgs(runs=(str(map_grid),), reps=200))
    sel = result["selection"]
    assert sel.maps == ["2s3z", "3m"] and sel.seeds == 3 and sel.budgets == BUDGETS
    assert "MMM left out: no runs of VBC+QMIX, FC, VDN, QMIX, SchedNet" in sel.notes
    assert "VDN on 3m: 4 seeds, the first 3 used (seeds 1, 2, 3)" in sel.notes
    scores = {r["method"]: r for r in result["scores"]}
    # VBC+VDN: 0.9, 0.8, 0.7 on both maps. Six scores, one cut at each end: IQM 0.8; mean and median 0.8.
    assert scores["vbc_vdn"]["iqm"] == pytest.approx(0.8) and scores["vbc_vdn"]["median"] == pytest.approx(0.8)
    assert scores["vdn"]["mean"] == pytest.approx(0.2)  # seed 4's 1.0 on 3m left out
    for r in scores.values():
        assert r["iqm_low"] <= r["iqm"] <= r["iqm_high"] and r["maps"] == 2
    # At half of each map's budget every run stands at half its final win rate.
    curve = {(r["method"], r["fraction"]): r for r in result["curve"]}
    assert curve[("vbc_vdn", 0.5)]["iqm"] == pytest.approx(0.4) and curve[("vbc_vdn", 1.0)]["iqm"] == pytest.approx(0.8)
    assert curve[("vbc_vdn", 0.0)]["iqm"] == 0.0
    poi = {(r["x"], r["y"]): r for r in result["improvement"]}
    assert len(poi) == len(aggregate.CLAIM_PAIRS)
    # Every VBC+VDN run beats every VDN run: P = 1; FC and VBC+VDN have the same scores: P = 0.5.
    assert poi[("vbc_vdn", "vdn")]["probability"] == 1.0 and poi[("vbc_vdn", "vdn")]["verdict"] == "better"
    assert poi[("vbc_vdn", "fc")]["probability"] == 0.5 and poi[("vbc_vdn", "fc")]["verdict"] == "no clear difference"
    assert poi[("vbc_qmix", "schednet")]["probability"] > 0.5
    # The same runs and seed give the same numbers.
    again = aggregate.aggregate(aggregate.AggregateArgs(runs=(str(map_grid),), reps=200))
    assert all(again[k] == result[k] for k in ("scores", "curve", "improvement"))
    text = aggregate.markdown(result, aggregate.AggregateArgs(runs=("x",), reps=200))
    assert "**Over 2 maps** (2s3z (1,000 steps), 3m (100 steps)), 3 seeds per map and method" in text
    assert "| VBC+VDN | VDN | 1.00 | [1.00, 1.00] | VBC+VDN better than VDN |" in text


def test_two_seeds_give_the_probability_of_improvement_but_no_verdict(map_grid):
    for run in find_runs(str(map_grid)):
        if run.seed == 3:
            shutil.rmtree(run.path)
    result = aggregate.aggregate(aggregate.AggregateArgs(runs=(str(map_grid),), reps=200))
    poi = {(r["x"], r["y"]): r for r in result["improvement"]}
    # Both VBC+VDN runs beat both VDN runs in every resample, yet two seeds are no test.
    assert poi[("vbc_vdn", "vdn")]["probability"] == 1.0 and poi[("vbc_vdn", "vdn")]["verdict"] == "untested: 2 seeds"
    text = aggregate.markdown(result, aggregate.AggregateArgs(runs=("x",), reps=200))
    assert "| VBC+VDN | VDN | 1.00 | [1.00, 1.00] | untested: 2 seeds |" in text


def test_a_map_just_begun_waits_while_another_has_three_seeds_of_every_method(map_grid):
    for run in find_runs(str(map_grid)):
        if run.env == "2s3z" and run.method == "fc" and run.seed >= 2:
            shutil.rmtree(run.path)
    sel = aggregate.select(aggregate.AggregateArgs(runs=(str(map_grid),)))
    assert sel.maps == ["3m"] and sel.seeds == 3  # not both maps cut to FC's one seed on 2s3z
    assert "2s3z left out: some method has 1 seed there, while other maps have 3 of every method" in sel.notes
    for run in find_runs(str(map_grid)):  # no map with three of each: every map, with the seeds all have
        if run.env == "3m" and run.method == "qmix" and run.seed == 3:
            shutil.rmtree(run.path)
    sel = aggregate.select(aggregate.AggregateArgs(runs=(str(map_grid),)))
    assert sel.maps == ["2s3z", "3m"] and sel.seeds == 1


def test_one_map_gives_the_probability_of_improvement_but_no_verdict(map_grid):
    result = aggregate.aggregate(aggregate.AggregateArgs(runs=(str(map_grid),), envs=("3m",), reps=200))
    poi = {(r["x"], r["y"]): r for r in result["improvement"]}
    # Three VBC+VDN runs beating three VDN runs on one map read [1, 1]: a per-map question, not one across maps.
    assert poi[("vbc_vdn", "vdn")]["probability"] == 1.0 and poi[("vbc_vdn", "vdn")]["verdict"] == "untested: 1 map"
    text = aggregate.markdown(result, aggregate.AggregateArgs(runs=("x",), reps=200))
    assert "| VBC+VDN | VDN | 1.00 | [1.00, 1.00] | untested: 1 map |" in text


def test_verdicts_on_the_probability_of_improvement():
    assert aggregate.verdict(0.55, 0.9) == "better"
    assert aggregate.verdict(0.1, 0.45) == "worse"
    assert aggregate.verdict(0.4, 0.6) == "no clear difference"


def test_aggregate_writes_its_tables_and_figures(map_grid, tmp_path, monkeypatch):
    out = str(tmp_path / "fig" / "agg")
    monkeypatch.setattr(sys, "argv", ["aggregate.py", "--runs", str(map_grid), "--reps", "100", "--out", out])
    aggregate.main()
    for suffix in (".md", "_scores.csv", "_curve.csv", "_improvement.csv", "_scores.png", "_scores.svg",
                   "_curve.png", "_curve.svg"):
        assert os.path.getsize(out + suffix) > 0
    assert len(list(csv.DictReader(open(out + "_scores.csv")))) == len(METHODS)


def test_bad_aggregate_requests_are_clear_errors_and_a_part_grid_aggregates(map_grid):
    with pytest.raises(ValueError, match="--methods takes vbc_vdn, vbc_qmix, fc, vdn, qmix, schednet; got dqn"):
        aggregate.aggregate(aggregate.AggregateArgs(runs=(str(map_grid),), methods=("dqn",)))
    # A grid part-way (MMM has only VBC+VDN's run so far): the methods without runs wait, not the map.
    only = aggregate.aggregate(aggregate.AggregateArgs(runs=(str(map_grid),), envs=("MMM",), reps=100))["selection"]
    assert only.maps == ["MMM"] and only.methods == ("vbc_vdn",)
    assert only.notes == ["no runs yet of VBC+QMIX, FC, VDN, QMIX, SchedNet: left out"]
    with pytest.raises(ValueError, match="--reps must be >= 100"):
        aggregate.aggregate(aggregate.AggregateArgs(runs=(str(map_grid),), reps=10))


# ----------------------------------------------------------------------------- cost

def test_cost_takes_each_runs_last_wall_time_which_a_resume_carries_over(tmp_path):
    root = tmp_path / "runs"
    for seed, wall in ((1, [0.0, 1800.0, 3600.0]), (2, [0.0, 900.0, 1800.0])):
        make_run(root, "3m", "vdn", seed, [0, 1000, 2000], {"wall_time": wall, "steps_per_second": [0, 1.1, 1.1]})
    # Resumed at step 2000 (wall time 3600): the clock goes on from the checkpoint's, and the last
    # session's steps/s (2000 steps in 1800 s) is not the run's.
    make_run(root, "3m", "fc", 1, [0, 2000, 4000], {"wall_time": [0.0, 3600.0, 5400.0],
                                                     "steps_per_second": [0.0, 0.56, 1.11]})
    make_run(root, "2s3z", "fc", 1, [0, 7200], {"wall_time": [0.0, 7200.0]})
    rows = cost.cost(cost.CostArgs(runs=(str(root),), threads_per_run=2))
    found = {(r["env"], r["method"]): r for r in rows}
    assert found[("3m", "vdn")]["hours"] == pytest.approx(1.5) and found[("3m", "vdn")]["hours_per_run"] == 0.75
    assert found[("3m", "vdn")]["env_steps_per_second"] == pytest.approx(4000 / 5400)
    assert found[("3m", "fc")]["hours"] == pytest.approx(1.5)  # not 1 + 1.5: the resumed session's clock carried on
    assert found[("3m", "fc")]["env_steps_per_second"] == pytest.approx(4000 / 5400)
    assert found[("3m", "all")]["hours"] == pytest.approx(3.0) and found[("3m", "all")]["runs"] == 3
    assert found[("all", "all")]["hours"] == pytest.approx(5.0) and found[("all", "all")]["cpu_hours"] == 10.0
    text = cost.markdown(rows, cost.CostArgs(runs=("x",), cores=16, threads_per_run=2))
    assert "on a 16-core CPU machine, 2 thread(s) per run, 8 run(s) at once: 5.0 run-hours" in text
    assert "| 3m | FC | 1 | 4,000 | 1.50 | 1.50 | 3.00 | 1 |" in text
    assert "with the buffer refilled from empty there: none." in text
    with pytest.raises(ValueError, match="--threads-per-run must be >= 1"):
        cost.cost(cost.CostArgs(runs=(str(root),), threads_per_run=0))


def test_vbc_carries_its_clock_over_a_resume(tmp_path):
    run_dir = short_run(tmp_path, env="signal", total_timesteps=200, test_episodes=0)
    before = find_runs(str(tmp_path))[0].metrics["wall_time"][-1]
    vbc.train(vbc.Args(resume=os.path.join(run_dir, "checkpoint.pt"), total_timesteps=400))
    (run,) = find_runs(str(tmp_path))
    wall = run.metrics["wall_time"]
    assert list(run.metrics["env_steps"]) == [0, 200, 400] and wall[-1] > before and (np.diff(wall) > 0).all()
    assert cost.training_seconds(run) == wall[-1]


def test_cost_names_the_runs_that_went_on_without_their_replay_files(tmp_path):
    run_dir = short_run(tmp_path, env="signal", total_timesteps=200, test_episodes=4)
    shutil.rmtree(os.path.join(run_dir, "replay"))
    vbc.train(vbc.Args(resume=os.path.join(run_dir, "checkpoint.pt"), total_timesteps=400, resume_without_replay=True))
    args = cost.CostArgs(runs=(str(tmp_path),))
    found = cost.selected_runs(args)
    assert cost.refilled(found) == ["signal VBC+VDN seed 3 at step 200"]
    text = cost.markdown(cost.cost(args, found), args, cost.refilled(found))
    assert "refilled from empty there: signal VBC+VDN seed 3 at step 200." in text


# ----------------------------------------------------------------------------- pooled Pareto front

INF = math.inf


def calibrated_run(root, method, seed, grid, episodes=256):
    path = make_run(root, "3m", method, seed, [0, 100], {"win_rate": [0.0, 0.5]})
    spec = {"model_env_steps": 100, "seed": vbc.VALIDATION_SEED, "episodes": episodes}
    with open(os.path.join(path, "calibration.json"), "w") as f:
        json.dump({"validation": spec, "grid": [{"delta1": d1, "delta2": d2, "win_rate": w, "beta": b}
                                                for d1, d2, w, b in grid], "choices": {}}, f)


def test_the_pooled_front_is_that_of_the_seed_means(tmp_path):
    # (delta1, delta2, win rate, beta) of two seeds; (0.3, 1e-3) only in seed 1's grid.
    calibrated_run(tmp_path, "vbc_vdn", 1, [(0.1, 1e-3, 0.8, 0.2), (0.1, 1e-2, 0.6, 0.1), (0.03, 1e-2, 0.4, 0.1),
                                            (INF, -INF, 0.9, 0.8), (-INF, INF, 0.3, 0.0), (0.3, 1e-3, 1.0, 0.0)])
    calibrated_run(tmp_path, "vbc_vdn", 2, [(0.1, 1e-3, 0.6, 0.4), (0.1, 1e-2, 0.6, 0.1), (0.03, 1e-2, 0.6, 0.2),
                                            (INF, -INF, 0.7, 0.6), (-INF, INF, 0.3, 0.0)])
    rows = pareto.pareto(pareto.ParetoArgs(runs=(str(tmp_path),)))
    pooled = {(r["delta1"], r["delta2"]): r for r in rows}
    assert len(rows) == 5 and (0.3, 1e-3) not in pooled
    # Means: (0.1, 1e-3) 0.7 at 0.3; (0.1, 1e-2) 0.6 at 0.1; (0.03, 1e-2) 0.5 at 0.15 (beaten by the
    # one before); full 0.8 at 0.7; none 0.3 at 0.
    assert pooled[(0.1, 1e-3)]["win_rate"] == pytest.approx(0.7) and pooled[(0.1, 1e-3)]["beta"] == pytest.approx(0.3)
    assert pooled[(0.1, 1e-3)]["win_rate_se"] == pytest.approx(0.1) and pooled[(0.1, 1e-3)]["seeds"] == 2
    assert {k for k, r in pooled.items() if r["pareto"]} == {(0.1, 1e-3), (0.1, 1e-2), (INF, -INF), (-INF, INF)}


def test_pareto_writes_a_figure_per_map_and_refuses_mixed_battles(tmp_path, monkeypatch):
    grid = [(0.1, 1e-3, 0.8, 0.2), (INF, -INF, 0.9, 0.8), (-INF, INF, 0.3, 0.0)]
    calibrated_run(tmp_path / "runs", "vbc_vdn", 1, grid)
    calibrated_run(tmp_path / "runs", "vbc_qmix", 1, grid)
    out = str(tmp_path / "fig" / "pareto")
    monkeypatch.setattr(sys, "argv", ["pareto.py", "--runs", str(tmp_path / "runs"), "--out", out])
    pareto.main()
    assert os.path.getsize(out + "_3m.png") > 0 and os.path.getsize(out + "_3m.svg") > 0
    assert {r["method"] for r in csv.DictReader(open(out + ".csv"))} == {"vbc_vdn", "vbc_qmix"}
    # A map named whose VBC runs have not started (no 2s3z run here) is left out beside one that has them.
    rows = pareto.pareto(pareto.ParetoArgs(runs=(str(tmp_path / "runs"),), envs=("3m", "2s3z")))
    assert {r["env"] for r in rows} == {"3m"}
    calibrated_run(tmp_path / "runs", "vbc_vdn", 2, grid, episodes=64)
    with pytest.raises(ValueError, match="the calibrations of VBC\\+VDN on 3m played different validation battles"):
        pareto.pareto(pareto.ParetoArgs(runs=(str(tmp_path / "runs"),)))
    with pytest.raises(ValueError, match="--methods takes VBC methods: vbc_vdn, vbc_qmix; got fc"):
        pareto.pareto(pareto.ParetoArgs(runs=(str(tmp_path / "runs"),), methods=("fc",)))
    with pytest.raises(ValueError, match="no calibrated run of vbc_vdn, vbc_qmix on 2s3z"):
        pareto.pareto(pareto.ParetoArgs(runs=(str(tmp_path / "runs"),), envs=("2s3z",)))


def test_the_report_takes_its_tables_from_the_files_the_scripts_wrote(tmp_path):
    from eval import report

    (tmp_path / "paper").mkdir()
    (tmp_path / "paper" / "table.md").write_text("| a | b |\n|---|---|\n| 1 | 2 |\n")
    text = report.fill("# Report\n\nProse.\n<!-- include paper/table.md -->\nMore prose.", str(tmp_path))
    assert text == ("# Report\n\nProse.\n<!-- from paper/table.md -->\n| a | b |\n|---|---|\n| 1 | 2 |\n"
                    "<!-- end of paper/table.md -->\nMore prose.\n")
    with pytest.raises(ValueError, match="line 2 includes 'paper/missing.md', which is not a file"):
        report.fill("x\n<!-- include paper/missing.md -->", str(tmp_path))


def test_the_readme_renews_its_included_table_in_place_and_keeps_its_prose(tmp_path):
    from eval import report

    (tmp_path / "paper").mkdir()
    (tmp_path / "paper" / "table.md").write_text("| new |\n")
    readme = ("# Project\n\nProse.\n<!-- from paper/table.md -->\n| old |\n|---|\n<!-- end of paper/table.md -->\n"
              "More prose.\n")
    assert report.refresh(readme, str(tmp_path)) == ("# Project\n\nProse.\n<!-- from paper/table.md -->\n| new |\n"
                                                     "<!-- end of paper/table.md -->\nMore prose.\n")
    with pytest.raises(ValueError, match="README.md holds no included block"):
        report.refresh("# Project\n", str(tmp_path), "README.md")
    with pytest.raises(ValueError, match="README.md includes 'paper/gone.md', which is not a file"):
        report.refresh("<!-- from paper/gone.md -->\nx\n<!-- end of paper/gone.md -->", str(tmp_path), "README.md")
    empty = "<!-- from paper/table.md -->\n<!-- end of paper/table.md -->"  # a block not yet filled
    filled = "<!-- from paper/table.md -->\n| new |\n<!-- end of paper/table.md -->"
    assert report.refresh(empty, str(tmp_path)) == filled


def test_runs_still_training_wait_for_their_final_model(lossy_runs):
    """A run without its final test is still training: neither calibrated nor played for message loss."""
    from eval import calibrate
    from tests.test_calibrate import GRID

    unfinished = next(r for r in find_runs(str(lossy_runs)) if r.method == "vbc_vdn" and r.seed == 2)
    os.remove(os.path.join(unfinished.path, "test.json"))
    rows, _ = robustness.robustness(robustness.RobustnessArgs(runs=(str(lossy_runs),), drop_probs=(0.5,), episodes=4))
    assert {(r["method"], r["seed"]) for r in rows} == {("vbc_vdn", 1), ("schednet", 1), ("schednet", 2)}
    summary = calibrate.calibrate(calibrate.CalibrateArgs(runs=(str(lossy_runs),), **GRID))
    assert {r["seed"] for r in summary} == {1} and not os.path.exists(os.path.join(unfinished.path, "calibration.json"))


def test_a_run_name_becomes_a_file_name_without_quotes_or_brackets():
    # The report's per-map figures (pareto_<map>.png, beta_episode_<map>.png) of maps named by options.
    assert file_name("MMM") == "MMM"
    assert file_name('MMM[unit_figures="ladder"]') == "MMM_unit_figures=ladder"
    assert file_name('6h_vs_8z[layout="open",unit_overrides={"hydralisk":{"hp":90}}]') == \
        "6h_vs_8z_layout=open_unit_overrides=_hydralisk_hp_90"
    done = subprocess.run([sys.executable, os.path.join(REPO, "eval", "runs.py"), "--file-name", '2s3z[terrain=false]'],
                          capture_output=True, text=True)
    assert done.stdout.strip() == "2s3z_terrain=false"  # what make_figures.sh asks for
