"""Thresholds chosen on validation battles by a stated rule and tested on held-out ones
(eval/calibrate.py), and VBC against SchedNet at equal talk (eval/equal_beta.py)."""

import dataclasses
import json
import math
import os
import shutil
import sys

import pytest

import vbc
from eval import calibrate, equal_beta
from eval.runs import find_runs, label
from eval.tradeoff import recommend

GRID = dict(delta1=(0.1, 1.0), delta2=(1e-3, 1e-2), validation_episodes=8, test_episodes=8)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> str:
    """Two seeds of VBC+VDN and SchedNet on 3m, a few hundred steps each, with their final tests."""
    root = str(tmp_path_factory.mktemp("runs"))
    for comm, name in (("vbc", "vbc_vdn"), ("schednet", "schednet")):
        for seed in (1, 2):
            vbc.train(vbc.Args(env="3m", comm=comm, exp_name=name, seed=seed, total_timesteps=400, eval_interval=400,
                               eval_episodes=4, test_episodes=8, num_envs=4, batch_size=4, train_every_episodes=2,
                               run_dir=root))
    return root


def test_the_budget_rule_takes_the_best_win_rate_within_the_budget():
    rows = [{"win_rate": 0.9, "return": 9.0, "beta": 0.5}, {"win_rate": 0.6, "return": 7.0, "beta": 0.04},
            {"win_rate": 0.6, "return": 8.0, "beta": 0.02}, {"win_rate": 0.4, "return": 6.0, "beta": 0.0}]
    assert calibrate.choose_within_budget(rows, 0.05) == 2  # 0.6 at the lower beta of the two
    assert calibrate.choose_within_budget(rows, 1.0) == 0
    assert calibrate.choose_within_budget(rows, 0.01) == 3
    silent = [{"win_rate": 0.0, "return": 3.0, "beta": 0.01}, {"win_rate": 0.0, "return": 5.0, "beta": 0.03}]
    assert calibrate.choose_within_budget(silent, 0.05) == 1  # no wins: the best mean return decides
    with pytest.raises(ValueError, match="no setting talks at most beta 0.001"):
        calibrate.choose_within_budget(silent, 0.001)


def test_each_run_is_calibrated_on_validation_battles_and_its_choices_tested_on_held_out_ones(runs, monkeypatch):
    summary = calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), beta_budget=(0.05,), schednet_fractions=(2,),
                                                          **GRID))
    schednet_beta = sum(r.test["beta"] for r in find_runs(runs) if r.method == "schednet") / 2
    vbc_runs = [r for r in find_runs(runs) if r.method == "vbc_vdn"]
    assert len(vbc_runs) == 2 and {(r["seed"], r["rule"]) for r in summary} == \
        {(s, rule) for s in (1, 2) for rule in ("paper", "budget 0.05", "schednet / 2")}
    for run in vbc_runs:
        result = json.load(open(os.path.join(run.path, "calibration.json")))
        assert result["validation"]["seed"] == vbc.VALIDATION_SEED != vbc.TEST_SEED
        grid = result["grid"]
        assert len(grid) == 2 * 2 + 2  # the grid, and the two ends: full communication and silence
        assert {(g["delta1"], g["delta2"]) for g in grid} >= {(math.inf, -math.inf), (-math.inf, math.inf)}
        assert os.path.isfile(os.path.join(run.path, "calibration.csv"))
        choices = result["choices"]
        paper = grid[recommend(grid, GRID["validation_episodes"])]
        assert (choices["paper"]["delta1"], choices["paper"]["delta2"]) == (paper["delta1"], paper["delta2"])
        within = [g for g in grid if g["beta"] <= 0.05]
        assert choices["budget 0.05"]["validation"]["beta"] <= 0.05
        assert choices["budget 0.05"]["validation"]["win_rate"] == max(g["win_rate"] for g in within)
        assert choices["schednet / 2"]["budget"] == pytest.approx(schednet_beta / 2)
        for choice in choices.values():  # the choice's figures on the test battles, the final test's
            assert (choice["test"]["seed"], choice["test"]["episodes"]) == (vbc.TEST_SEED, 8)

    # A second call replays nothing; a new budget plays only its choice's test battles, if new.
    played = []
    evaluate_settings = calibrate.evaluate_settings
    monkeypatch.setattr(calibrate, "evaluate_settings", lambda a: played.append(a) or evaluate_settings(a))
    again = calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), beta_budget=(0.05,), schednet_fractions=(2,),
                                                        **GRID))
    assert again == summary and played == []
    means = {(r["method"], r["rule"]): r for r in calibrate.over_seeds(summary)}
    paper = [r["test_win_rate"] for r in summary if r["rule"] == "paper"]
    assert means[("vbc_vdn", "paper")]["seeds"] == 2
    assert means[("vbc_vdn", "paper")]["test_win_rate"] == pytest.approx(sum(paper) / 2)
    assert means[("vbc_vdn", "paper")]["test_win_rate_se"] == pytest.approx(abs(paper[0] - paper[1]) / 2)
    assert "| 3m | VBC+VDN | paper | 2 |" in calibrate.markdown(summary)
    calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), beta_budget=(0.05, 0.2), schednet_fractions=(2,),
                                                **GRID))
    assert all(a.seed == vbc.TEST_SEED and len(a.delta1) == 1 for a in played) and len(played) <= 2


def test_the_summary_shows_the_particle_worlds_by_return_as_their_rules_rank():
    """Nobody wins a particle world: its rows show return (the rules' figure there), the battles' win rate."""
    def row(env, seed, win_rate, ret):
        return {"env": env, "method": "vbc_vdn", "seed": seed, "rule": "paper", "budget": None, "delta1": 0.1,
                "delta2": 1e-3, "validation_win_rate": win_rate, "validation_return": ret, "validation_beta": 0.1,
                "test_win_rate": win_rate, "test_win_rate_se": 0.01, "test_return": ret, "test_return_se": 1.5,
                "test_beta": 0.1, "test_beta_se": 0.01}

    text = calibrate.markdown([row("3m", 1, 0.5, 12.0), row("3m", 2, 0.7, 14.0),
                               row("predator_prey", 1, 0.0, 18.0), row("predator_prey", 2, 0.0, 22.0)])
    battles, particles = text.split("**Over seeds, particle worlds")
    assert "| 3m | VBC+VDN | paper | 2 | 60.0% ± 10.0% |" in battles and "predator_prey" not in battles
    assert "| predator_prey | VBC+VDN | paper | 2 | 20.00 ± 2.00 |" in particles and "3m" not in particles
    assert "| predator_prey | VBC+VDN | 1 | paper | 0.1 | 0.001 | 18.00 | 0.1000 | 18.00 ± 1.50 |" in particles
    assert "win rate" not in particles and "%" not in particles


def test_validation_episodes_default_to_the_battles_256_unless_given(runs):
    run = find_runs(runs)[0]
    assert calibrate.validation_episodes(run, calibrate.CalibrateArgs(runs=(runs,))) == 256
    assert calibrate.validation_episodes(run, calibrate.CalibrateArgs(runs=(runs,), validation_episodes=8)) == 8


def test_the_chosen_settings_test_figures_are_the_models_on_the_test_battles(runs):
    calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), **GRID))
    run = next(r for r in find_runs(runs) if r.method == "vbc_vdn")
    choice = json.load(open(os.path.join(run.path, "calibration.json")))["choices"]["paper"]
    learner, run_args = vbc.load_learner(run.file("model.pt"))
    learner.args = vbc.dataclasses.replace(run_args, delta1=choice["delta1"], delta2=choice["delta2"])
    played = vbc.test_battles(learner, "3m", {}, 8)
    assert {k: played[k] for k in ("win_rate", "beta")} == {k: choice["test"][k] for k in ("win_rate", "beta")}


@pytest.mark.parametrize("overrides, message", [
    ({"beta_budget": (0.0,)}, "finite numbers > 0"),
    ({"validation_episodes": 1}, "--validation-episodes must be >= 2"),
    ({"delta1": (math.inf,)}, "finite numbers"),
    ({"envs": ("2s3z",)}, "no VBC runs of vbc_vdn, vbc_qmix under"),
])
def test_bad_calibrations_are_clear_errors(runs, overrides, message):
    with pytest.raises(ValueError, match=message):
        calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), **{**GRID, **overrides}))


def test_vbc_at_a_fraction_of_schednets_beta_is_compared_on_the_same_test_battles(runs, tmp_path, monkeypatch):
    calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), schednet_fractions=(2, 10), **GRID))
    out = str(tmp_path / "equal_beta")
    monkeypatch.setattr(sys, "argv", ["equal_beta.py", "--runs", runs, "--out", out])
    equal_beta.main()
    rows = {(r["method"], r["rule"]): r for r in equal_beta.table_rows(find_runs(runs), "3m")}
    assert set(rows) == {("schednet", "k = 1"), ("vbc_vdn", "beta <= schednet / 2"),
                         ("vbc_vdn", "beta <= schednet / 10")}
    schednet = [r.test for r in find_runs(runs) if r.method == "schednet"]
    assert rows[("schednet", "k = 1")]["win_rate"] == pytest.approx(sum(t["win_rate"] for t in schednet) / 2)
    half = rows[("vbc_vdn", "beta <= schednet / 2")]
    assert half["win_rate_vs_schednet"] == pytest.approx(half["win_rate"] - rows[("schednet", "k = 1")]["win_rate"])
    for ext in (".csv", ".md", "_3m.png", "_3m.svg"):
        assert os.path.isfile(out + ext)
    assert "beta <= schednet / 10" in open(out + ".md").read()


def test_runs_without_their_model_are_summarized_from_their_calibration(runs, tmp_path):
    """Only seed 1's model.pt is committed: a fresh clone remakes the tables from calibration.json."""
    asked = calibrate.CalibrateArgs(runs=(str(tmp_path / "runs"),), beta_budget=(0.05,), **GRID)
    calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), beta_budget=(0.05,), **GRID))
    shutil.copytree(runs, asked.runs[0], ignore=shutil.ignore_patterns("model.pt", "checkpoint.pt", "replay"))
    assert calibrate.calibrate(asked) == calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), beta_budget=(0.05,),
                                                                                        **GRID))
    with pytest.raises(ValueError, match="has no model.pt and its calibration.json does not hold what was asked"):
        calibrate.calibrate(dataclasses.replace(asked, validation_episodes=4))


def test_the_tables_take_vbc_at_its_calibrated_thresholds_when_asked(runs):
    from eval import beta_table, claims

    calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), **GRID))
    chosen = [json.load(open(os.path.join(r.path, "calibration.json")))["choices"]["paper"]["test"]
              for r in find_runs(runs) if r.method == "vbc_vdn"]
    own = [r.test for r in find_runs(runs) if r.method == "vbc_vdn"]
    for thresholds, tests in (("own", own), ("calibrated", chosen)):
        rows = beta_table.table(beta_table.TableArgs(runs=(runs,), thresholds=thresholds))
        vbc_row = next(r for r in rows if r["method"] == "vbc_vdn")
        assert vbc_row["win_rate"] == pytest.approx(sum(t["win_rate"] for t in tests) / 2)
        assert vbc_row["beta"] == pytest.approx(sum(t["beta"] for t in tests) / 2)
        schednet = next(r for r in rows if r["method"] == "schednet")  # SchedNet has no thresholds: the same
        schednet_tests = [r.test for r in find_runs(runs) if r.method == "schednet"]
        assert schednet["beta"] == pytest.approx(sum(t["beta"] for t in schednet_tests) / 2)
    assert "calibrate.py's paper rule chose" in beta_table.markdown(rows)
    claimed = claims.claims(claims.ClaimsArgs(runs=(runs,), thresholds="calibrated"))
    assert "calibrate.py's paper rule chose" in claimed[0]["source"]


def test_the_headline_table_shows_vbc_calibrated_with_its_own_thresholds_in_brackets(runs):
    from eval import beta_table

    calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), **GRID))
    rows = {t: beta_table.table(beta_table.TableArgs(runs=(runs,), thresholds=t)) for t in ("own", "calibrated")}
    text = beta_table.headline(rows["calibrated"], rows["own"], min_seeds=2)
    env = rows["own"][0]["env"]
    assert text.splitlines()[0] == f"| method | {env} win rate | {env} beta |"
    for method in ("vbc_vdn", "schednet"):
        own, chosen = (next(r for r in rows[t] if r["method"] == method) for t in ("own", "calibrated"))
        cells = next(line for line in text.splitlines() if line.startswith(f"| {label(method)} |")).split(" | ")[1:]
        if method == "vbc_vdn":
            assert cells[0] == f"{beta_table.short(chosen['win_rate'])} ({beta_table.short(own['win_rate'])})"
        else:  # no thresholds, no brackets
            assert cells[0] == beta_table.short(own["win_rate"])
    assert beta_table.headline(rows["calibrated"], rows["own"], min_seeds=3).startswith(
        "No map has 3 seeds of every method (VBC+VDN, ")


def test_single_model_figures_play_vbc_at_its_calibrated_thresholds(runs):
    from eval.runs import load_learner

    calibrate.calibrate(calibrate.CalibrateArgs(runs=(runs,), **GRID))
    run = next(r for r in find_runs(runs) if r.method == "vbc_vdn")
    choice = json.load(open(os.path.join(run.path, "calibration.json")))["choices"]["paper"]
    learner, run_args = load_learner(run.file("model.pt"), "calibrated")
    assert (learner.args.delta1, learner.args.delta2) == (run_args.delta1, run_args.delta2) == \
        (choice["delta1"], choice["delta2"])
    assert load_learner(run.file("model.pt"))[1].delta1 == run.args["delta1"]  # its own, by default
    schednet = next(r for r in find_runs(runs) if r.method == "schednet")
    assert load_learner(schednet.file("model.pt"), "calibrated")[1].comm == "schednet"  # nothing to calibrate


def test_the_particle_worlds_table_takes_vbc_at_its_calibrated_thresholds(tmp_path):
    from eval import mpe_table
    from eval.runs import calibrated

    root = str(tmp_path)
    vbc.train(vbc.Args(env="predator_prey", exp_name="vbc_vdn", total_timesteps=200, eval_interval=200,
                       eval_episodes=2, test_episodes=8, num_envs=4, batch_size=4, run_dir=root))
    calibrate.calibrate(calibrate.CalibrateArgs(runs=(root,), **GRID))
    (run,) = find_runs(root)
    assert calibrate.validation_episodes(run, calibrate.CalibrateArgs(runs=(root,))) == 64  # mpe2 is slow
    chosen = json.load(open(os.path.join(run.path, "calibration.json")))["choices"]["paper"]["test"]
    assert {"catches", "catches_se"} <= set(chosen)  # the env's own figures, played at the chosen thresholds
    for thresholds, test in (("own", run.test), ("calibrated", chosen)):
        args = mpe_table.MpeTableArgs(runs=(root,), random_episodes=0, thresholds=thresholds)
        (row,) = mpe_table.table(args, reference_catches=2.0)
        assert (row["catches"], row["beta"]) == pytest.approx((test["catches"], test["beta"]))
        assert row["normalized_score"] == pytest.approx(test["catches"] / 2.0)
    # A calibration.json from before the env's figures were kept: its thresholds' catches are unknown, and
    # those of test.json (other thresholds) must not stand beside its beta.
    older = {k: v for k, v in chosen.items() if not k.startswith("catches")}
    run.__dict__["calibration"] = {**run.calibration, "choices": {"paper": {**run.calibration["choices"]["paper"],
                                                                            "test": older}}}
    assert "catches" not in calibrated(run).test and calibrated(run).test["beta"] == chosen["beta"]
