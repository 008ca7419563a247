"""eval/'s tables and figures on hand-written run folders with known numbers, and on short real runs."""

import csv
import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image
from scipy import stats

import vbc
from envs.combat.render import COMM
from eval import beta_table, claims, mpe_table, plot_beta_episode, plot_curves, render_battles, tradeoff
from eval.runs import aligned, find_runs, mean_ci, read_metrics, run_path, write_rows

T_975_2 = 4.302652729911275  # Student t, 97.5% quantile, 2 degrees of freedom (3 seeds)


def make_run(root, env, method, seed, steps, columns, stamp=0, env_kwargs="{}", test=None):
    """A run folder as vbc.py leaves it: args.json, metrics.csv and, given ``test``, test.json at
    the last step (checkpoints left out)."""
    path = os.path.join(str(root), f"{env}__{method}__{seed}__{stamp}")
    os.makedirs(path)
    with open(os.path.join(path, "args.json"), "w") as f:
        json.dump({"env": env, "exp_name": method, "seed": seed, "env_kwargs": env_kwargs}, f)
    fields = [f for f in vbc.METRIC_FIELDS if f != "env_steps"]
    extra = [c for c in columns if c not in vbc.METRIC_FIELDS]
    with open(os.path.join(path, "metrics.csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["env_steps", *fields, *extra])
        for i, step in enumerate(steps):
            writer.writerow([step, *(columns.get(c, [0.0] * len(steps))[i] for c in fields),
                             *(columns[c][i] for c in extra)])
    if test is not None:
        with open(os.path.join(path, "test.json"), "w") as f:
            json.dump({"env_steps": steps[-1], "episodes": 256, **test}, f)
    return path


# ----------------------------------------------------------------------------- reading runs, statistics

def test_mean_ci_is_the_student_t_interval():
    mean, low, high = mean_ci(np.array([[0.2], [0.4], [0.6]]))
    half = T_975_2 * 0.2 / math.sqrt(3)  # sample std of 0.2, 0.4, 0.6 is 0.2
    assert mean[0] == pytest.approx(0.4)
    assert low[0] == pytest.approx(0.4 - half) and high[0] == pytest.approx(0.4 + half)
    mean, low, high = mean_ci(np.array([[0.7, 0.1]]))  # one seed: no interval
    assert list(low) == list(mean) == list(high) == [0.7, 0.1]


def test_find_runs_keeps_the_most_advanced_restart_and_skips_other_folders(tmp_path):
    make_run(tmp_path, "3m", "vdn", 1, [0, 100], {"win_rate": [0.0, 0.5]}, stamp=1)
    make_run(tmp_path, "3m", "vdn", 1, [0, 100, 200], {"win_rate": [0.0, 0.5, 0.75]}, stamp=2)
    make_run(tmp_path, "3m", "vbc_vdn", 1, [0], {"win_rate": [0.25]})
    os.makedirs(tmp_path / "logs")  # not a run folder
    runs = find_runs(str(tmp_path))
    assert [(r.method, r.env_steps) for r in runs] == [("vbc_vdn", 0), ("vdn", 200)]  # the paper's method order


def test_run_path_names_the_restart_find_runs_keeps_and_what_exists_when_none_matches(tmp_path):
    make_run(tmp_path, "3m", "vdn", 1, [0, 100, 200], {"win_rate": [0.0, 0.5, 0.75]}, stamp=1)
    make_run(tmp_path, "3m", "vdn", 1, [0], {"win_rate": [0.0]}, stamp=2)  # newer folder, fewer steps
    assert run_path(str(tmp_path), "3m", "vdn", 1) == os.path.join(str(tmp_path), "3m__vdn__1__1")
    with pytest.raises(ValueError, match="no run of qmix seed 1 on 3m.*vdn seed 1"):
        run_path(str(tmp_path), "3m", "qmix", 1)


def test_the_shell_scripts_way_to_find_a_run_works_from_a_plain_checkout(tmp_path):
    # scripts/*.sh call `python eval/runs.py` with no PYTHONPATH set: it must find the repository.
    make_run(tmp_path, "3m", "vdn", 1, [0, 100], {"win_rate": [0.0, 0.5]}, stamp=1)
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "eval", "runs.py")
    environment = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    found = subprocess.run([sys.executable, script, "--runs", str(tmp_path), "3m", "vdn", "1"], env=environment,
                           cwd=str(tmp_path), capture_output=True, text=True)
    assert found.returncode == 0, found.stderr
    assert found.stdout.strip() == os.path.join(str(tmp_path), "3m__vdn__1__1")
    missing = subprocess.run([sys.executable, script, "--runs", str(tmp_path), "3m", "qmix", "1"], env=environment,
                             cwd=str(tmp_path), capture_output=True, text=True)
    assert missing.returncode != 0 and "error: no run of qmix seed 1 on 3m" in missing.stderr
    assert "Traceback" not in missing.stderr


def test_a_row_cut_short_by_a_killed_run_is_skipped(tmp_path):
    path = make_run(tmp_path, "3m", "vdn", 1, [0, 100], {"win_rate": [0.0, 0.5]})
    with open(os.path.join(path, "metrics.csv"), "a") as f:
        f.write("200,12,0.")  # the process died while writing
    metrics = read_metrics(os.path.join(path, "metrics.csv"))
    assert list(metrics["env_steps"]) == [0, 100] and list(metrics["win_rate"]) == [0.0, 0.5]


def test_runs_evaluated_at_other_steps_are_interpolated_up_to_the_shortest(tmp_path):
    make_run(tmp_path, "3m", "vdn", 1, [0, 100, 200, 300], {"win_rate": [0.0, 0.2, 0.4, 0.6]})
    make_run(tmp_path, "3m", "vdn", 2, [0, 200], {"win_rate": [0.0, 0.8]})
    steps, values = aligned(find_runs(str(tmp_path)), "win_rate")
    assert list(steps) == [0, 100, 200]
    np.testing.assert_allclose(values, [[0.0, 0.2, 0.4], [0.0, 0.4, 0.8]])


# ----------------------------------------------------------------------------- curves and tables

@pytest.fixture
def grid(tmp_path):
    """3s_vs_4z: VBC+VDN with three seeds, SchedNet with one; navigation: two methods."""
    root = tmp_path / "runs"
    for seed, wins in zip([1, 2, 3], [[0.0, 0.2, 0.5], [0.0, 0.4, 0.7], [0.0, 0.6, 0.9]], strict=True):
        make_run(root, "3s_vs_4z", "vbc_vdn", seed, [0, 1000, 2000],
                 {"win_rate": wins, "beta": [0.5, 0.1, 0.05 + 0.01 * seed]})
    make_run(root, "3s_vs_4z", "schednet", 1, [0, 1000, 2000], {"win_rate": [0.0, 0.1, 0.3], "beta": [1 / 3] * 3})
    for method, distance in (("vbc_vdn", [0.6, 0.4]), ("vdn", [0.6, 0.5])):
        for seed, shift in ((1, 0.0), (2, 0.02)):
            make_run(root, "navigation", method, seed, [0, 500],
                     {"distance": [d + shift for d in distance], "collisions": [3.0, 1.0 + shift],
                      "beta": [0.2, 0.1]})
    for method, catches in (("vbc_vdn", [1.0, 6.0]), ("qmix", [1.0, 3.0])):
        make_run(root, "predator_prey", method, 1, [0, 500], {"catches": catches})
    return root


def test_win_rate_curves_are_the_seed_mean_with_a_t_band(grid, tmp_path):
    args = plot_curves.CurveArgs(runs=(str(grid),), out=str(tmp_path / "fig" / "win"), envs=("3s_vs_4z",))
    rows = plot_curves.curves(args)
    vbc_rows = [r for r in rows if r["method"] == "vbc_vdn"]
    assert [r["env_steps"] for r in vbc_rows] == [0, 1000, 2000] and vbc_rows[0]["seeds"] == 3
    final = vbc_rows[-1]
    half = T_975_2 * 0.2 / math.sqrt(3)  # 0.5, 0.7, 0.9
    assert final["mean"] == pytest.approx(0.7) and final["high"] - final["mean"] == pytest.approx(half)
    sched = [r for r in rows if r["method"] == "schednet"][-1]
    assert sched["mean"] == sched["low"] == sched["high"] == 0.3  # one seed, no band
    plot_curves.plot(rows, args.metric, args.out, args.confidence)
    write_rows(rows, args.out + ".csv")
    assert Image.open(args.out + ".png").size[0] > 300 and os.path.getsize(args.out + ".svg") > 1000
    assert len(list(csv.DictReader(open(args.out + ".csv")))) == len(rows)
    # Redrawn from the same runs, the figure files are byte for byte the same (committed figures
    # change only when their runs do).
    first = {ext: open(f"{args.out}.{ext}", "rb").read() for ext in ("png", "svg")}
    plot_curves.plot(rows, args.metric, args.out, args.confidence)
    assert {ext: open(f"{args.out}.{ext}", "rb").read() for ext in ("png", "svg")} == first


def test_smoothing_averages_each_seed_over_its_last_evaluations(grid):
    args = plot_curves.CurveArgs(runs=(str(grid),), envs=("3s_vs_4z",), methods=("vbc_vdn",), smooth=2)
    means = [r["mean"] for r in plot_curves.curves(args)]
    # seed means per step: 0, 0.4, 0.7; trailing pairs: 0, 0.2, 0.55
    assert means == pytest.approx([0.0, 0.2, 0.55])
    with pytest.raises(ValueError, match="--smooth must be >= 1"):
        plot_curves.curves(plot_curves.CurveArgs(runs=(str(grid),), smooth=0))


def test_panels_and_columns_follow_the_order_of_envs_asked_for(grid):
    rows = plot_curves.curves(plot_curves.CurveArgs(runs=(str(grid),), metric="beta", envs=("navigation", "3s_vs_4z")))
    assert list(dict.fromkeys(r["env"] for r in rows)) == ["navigation", "3s_vs_4z"]
    rows = beta_table.table(beta_table.TableArgs(runs=(str(grid),), envs=("navigation", "3s_vs_4z")))
    assert list(dict.fromkeys(r["env"] for r in rows)) == ["navigation", "3s_vs_4z"]


def test_curves_of_a_missing_metric_or_env_are_clear_errors(grid, tmp_path):
    with pytest.raises(ValueError, match="has no column 'distance'"):
        plot_curves.curves(plot_curves.CurveArgs(runs=(str(grid),), metric="distance", envs=("3s_vs_4z",)))
    with pytest.raises(ValueError, match="no run folders found in .* for envs MMM"):
        plot_curves.curves(plot_curves.CurveArgs(runs=(str(grid),), envs=("MMM",)))


def test_runs_with_other_env_options_are_named_apart_and_found_by_that_name(tmp_path):
    smaclite = json.dumps({"auto_acquire": False})
    make_run(tmp_path, "3s_vs_4z", "vbc_vdn", 1, [0, 100], {"beta": [0.5, 0.25]}, stamp=1, env_kwargs=smaclite)
    make_run(tmp_path, "3s_vs_4z", "vbc_vdn", 1, [0], {"beta": [0.5]}, stamp=2,
             env_kwargs=json.dumps({"auto_acquire": True}))  # the default: the same as no option
    assert sorted(r.env for r in find_runs(str(tmp_path))) == ["3s_vs_4z", "3s_vs_4z[auto_acquire=false]"]
    assert run_path(str(tmp_path), "3s_vs_4z[auto_acquire=false]", "vbc_vdn", 1).endswith("__1")
    assert run_path(str(tmp_path), "3s_vs_4z", "vbc_vdn", 1).endswith("__2")
    rows = beta_table.table(beta_table.TableArgs(runs=(str(tmp_path),), last=1, envs=("3s_vs_4z[auto_acquire=false]",)))
    assert [(r["beta"], r["paper_beta"]) for r in rows] == [(0.25, 0.0507)]  # still the paper's 3s_vs_4z figure


def test_beta_table_has_our_end_of_training_values_beside_the_papers(grid):
    rows = beta_table.table(beta_table.TableArgs(runs=(str(grid),), last=1, envs=("3s_vs_4z",)))
    found = {r["method"]: r for r in rows}
    assert found["vbc_vdn"]["beta"] == pytest.approx(0.07)  # 0.06, 0.07, 0.08
    assert found["vbc_vdn"]["beta_ci"] == pytest.approx(T_975_2 * 0.01 / math.sqrt(3))
    assert found["vbc_vdn"]["win_rate"] == pytest.approx(0.7) and found["vbc_vdn"]["paper_beta"] == 0.0507
    assert found["schednet"]["beta"] == pytest.approx(1 / 3) and found["schednet"]["seeds"] == 1
    text = beta_table.markdown(rows)
    assert "| VBC+VDN | 7.0% ± 2.5% (5.07%) |" in text and "| SchedNet | 33.3% (33.30%) |" in text
    # --last 2 averages the last two evaluations of each seed: (0.2+0.5 + 0.4+0.7 + 0.6+0.9) / 6
    rows = beta_table.table(beta_table.TableArgs(runs=(str(grid),), last=2, envs=("3s_vs_4z",)))
    assert rows[0]["win_rate"] == pytest.approx(0.55)


def test_tables_and_claims_take_each_runs_final_test_where_it_has_one(tmp_path):
    for seed, (last, test) in enumerate([(0.2, 0.5), (0.4, 0.7)], start=1):
        make_run(tmp_path, "3m", "vdn", seed, [0, 100], {"win_rate": [0.0, last], "beta": [0.0, 0.0]},
                 test={"win_rate": test, "beta": 0.0})
    (row,) = beta_table.table(beta_table.TableArgs(runs=(str(tmp_path),), last=1))
    assert row["win_rate"] == pytest.approx(0.6)  # the tests' 0.5 and 0.7, not the evaluations' 0.2 and 0.4
    assert "each run: its final test (256 held-out battles)" in beta_table.markdown([row])
    # A seed without one (an older run) gives its evaluations, and the caption says which did what.
    make_run(tmp_path, "3m", "vdn", 3, [0, 100], {"win_rate": [0.0, 0.3], "beta": [0.0, 0.0]})
    (row,) = beta_table.table(beta_table.TableArgs(runs=(str(tmp_path),), last=1))
    assert row["win_rate"] == pytest.approx(0.5)
    assert "its final test (256 held-out battles) where it has one (2 of 3 runs), else the mean of its last 1" \
        in row["source"]
    for seed in (1, 2, 3):
        make_run(tmp_path, "3m", "qmix", seed, [0, 100], {"win_rate": [0.0, 0.1], "beta": [0.0, 0.0]},
                 test={"win_rate": 0.1, "beta": 0.0})
    rows = claims.claims(claims.ClaimsArgs(runs=(str(tmp_path),), last=1))
    assert {r["source"] for r in rows} == {"its final test (256 held-out battles) where it has one (5 of 6 runs), "
                                           "else the mean of its last 1 evaluations"}


def test_a_seed_trained_further_is_summarized_at_the_other_seeds_budget(tmp_path):
    make_run(tmp_path, "2s3z", "vdn", 1, [0, 100, 200, 300], {"win_rate": [0.0, 0.2, 0.4, 0.9]})
    make_run(tmp_path, "2s3z", "vdn", 2, [0, 100, 200], {"win_rate": [0.0, 0.3, 0.6]})
    (row,) = beta_table.table(beta_table.TableArgs(runs=(str(tmp_path),), last=2, envs=("2s3z",)))
    # Both at steps 100-200: (0.2 + 0.4 + 0.3 + 0.6) / 4, not seed 1's 0.4 and 0.9 at step 300.
    assert row["env_steps"] == 200 and row["win_rate"] == pytest.approx(0.375)


def test_mpe_table_navigation_and_predator_scores(grid):
    rows = mpe_table.table(mpe_table.MpeTableArgs(runs=(str(grid),), last=1, random_episodes=4), reference_catches=3.0)
    nav = {r["method"]: r for r in rows if r["env"] == "navigation"}
    # Random play's row: its own battles' figures, the same as a direct call on those battles.
    assert nav["random"]["distance"] == pytest.approx(mpe_table.random_play("navigation", 4)["distance"])
    assert nav["random"]["beta"] == 0.0 and 0.0 < nav["random"]["distance"] < 2.0
    # Parked on the landmarks: no distance, and a collision for each pair of landmarks closer than two radii.
    battles = vbc.make_env("navigation", 4, vbc.TEST_SEED, {})
    battles.reset(seed=vbc.TEST_SEED)
    close = [sum(np.linalg.norm(p - q) < 0.3 for i, p in enumerate(lm) for q in lm[i + 1:])
             for lm in ([mark.state.p_pos for mark in g.unwrapped.world.landmarks] for g in battles.envs)]
    assert nav["parked"]["distance"] == 0.0 and nav["parked"]["collisions"] == pytest.approx(25 * np.mean(close))
    assert nav["vbc_vdn"]["distance"] == pytest.approx(0.41) and nav["vdn"]["distance"] == pytest.approx(0.51)
    assert nav["vbc_vdn"]["collisions"] == pytest.approx(1.01) and nav["vbc_vdn"]["paper_distance"] == 2.687
    pp = {r["method"]: r for r in rows if r["env"] == "predator_prey"}
    assert pp["vbc_vdn"]["normalized_score"] == pytest.approx(2.0) and pp["qmix"]["normalized_score"] == 1.0
    text = mpe_table.markdown(rows)
    assert "| VBC+VDN | 2 | 500 | 0.410 ± " in text and "(2.687)" in text
    assert "| QMIX | 1 | 500 | 3.00 | 1.000 |" in text
    assert "| random play | - | - |" in text and "random play on the 4 test battles" in text
    assert "| parked on the landmarks | - | - | 0.000 |" in text


# ----------------------------------------------------------------------------- the paper's claims

# Per-seed end-of-training win rates and betas of a made-up 2s3z grid (3 seeds a method).
CLAIM_WINS = {"vbc_vdn": [0.9, 0.8, 0.85], "vbc_qmix": [0.7, 0.75, 0.8], "fc": [0.8, 0.9, 0.7],
              "schednet": [0.5, 0.6, 0.55], "vdn": [0.3, 0.4, 0.35], "qmix": [0.2, 0.3, 0.25]}
CLAIM_BETAS = {"vbc_vdn": [0.09, 0.1, 0.11], "vbc_qmix": [0.28, 0.3, 0.32], "fc": [0.88, 0.9, 0.92],
               "schednet": [0.38, 0.4, 0.42], "vdn": [0.0] * 3, "qmix": [0.0] * 3}


@pytest.fixture
def claim_grid(tmp_path):
    for method, wins in CLAIM_WINS.items():
        for seed, win in enumerate(wins, start=1):
            make_run(tmp_path, "2s3z", method, seed, [0, 100, 200],
                     {"win_rate": [0.0, 0.1, win], "beta": [0.5, 0.5, CLAIM_BETAS[method][seed - 1]]})
    # Seed 4 of VBC+VDN went on to 300 steps and lost everything there: compared at the grid's 200.
    make_run(tmp_path, "2s3z", "vbc_vdn", 4, [0, 100, 200, 300],
             {"win_rate": [0.0, 0.1, 0.85, 0.0], "beta": [0.5, 0.5, 0.1, 0.9]})
    return tmp_path


def test_claims_are_welch_tests_on_per_seed_values_at_the_common_budget(claim_grid):
    rows = claims.claims(claims.ClaimsArgs(runs=(str(claim_grid),), last=1))
    found = {(r["claim"][0], r["a"], r["b"]): r for r in rows}
    assert {r["env_steps"] for r in rows} == {200}
    # VBC+VDN (0.9, 0.8, 0.85, 0.85) against VDN (0.3, 0.4, 0.35), by Welch's formulas.
    a, b = np.array([0.9, 0.8, 0.85, 0.85]), np.array([0.3, 0.4, 0.35])
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    row = found[("1", "vbc_vdn", "vdn")]
    assert row["a_mean"] == pytest.approx(0.85) and row["seeds_a"] == 4
    assert row["p"] == pytest.approx(2 * stats.t.sf(t, dof)) and row["verdict"] == "holds"
    pooled = found[("1", "vbc_vdn+vbc_qmix+fc+schednet", "vdn+qmix")]
    assert (pooled["seeds_a"], pooled["seeds_b"]) == (13, 6) and pooled["b_mean"] == pytest.approx(0.3)
    assert found[("2", "vbc_qmix", "schednet")]["verdict"] == "holds"
    # VBC+QMIX wins a little less than FC (0.75 vs 0.8): within the 10-point margin, but three seeds a
    # side do not show it (non-inferiority: Welch's test of 0.8, 0.85, 0.9 against 0.8, 0.9, 0.7).
    fc = found[("3", "vbc_qmix", "fc")]
    assert fc["difference"] == pytest.approx(-0.05) and fc["margin"] == 0.1
    assert fc["p"] == pytest.approx(stats.ttest_ind([0.8, 0.85, 0.9], [0.8, 0.9, 0.7], equal_var=False).pvalue)
    assert fc["p"] > 0.05 and fc["verdict"] == "leans"
    assert (fc["beta_a"], fc["beta_b"]) == (pytest.approx(0.3), pytest.approx(0.9))
    # Claim 4: SchedNet's betas (0.38, 0.4, 0.42) against twice VBC+VDN's (0.09, 0.1, 0.11, 0.1).
    beta_claim = found[("4", "vbc_vdn", "schednet")]
    assert beta_claim["ratio"] == pytest.approx(4.0)
    assert beta_claim["p"] == pytest.approx(stats.ttest_ind([0.38, 0.4, 0.42], [0.18, 0.2, 0.22, 0.2],
                                                            equal_var=False).pvalue)
    assert beta_claim["p"] < 0.05 and beta_claim["verdict"] == "holds"
    assert found[("4", "vbc_qmix", "schednet")]["verdict"] == "fails"  # 0.4 against 2 x 0.3, clearly below
    text = claims.markdown(rows, claims.ClaimsArgs(last=1))
    assert "*2s3z* (200 steps; each run: mean of its last 1 evaluations)" in text
    assert "| 4 beta 2-10x below SchedNet's | VBC+QMIX vs SchedNet" in text
    assert f"| {beta_claim['p']:.3f} | 10.0% vs 40.0%: 4.0x | holds |" in text


def test_a_scenario_with_one_side_only_is_named_untestable_not_left_blank(claim_grid):
    # While a grid is under way a scenario may hold only VBC runs: its table must say why it is empty.
    for seed in (1, 2):
        make_run(claim_grid, "3m", "vbc_vdn", seed, [0, 100], {"win_rate": [0.0, 0.5], "beta": [0.2, 0.1]})
    rows = claims.claims(claims.ClaimsArgs(runs=(str(claim_grid),), last=1))
    untestable = [r for r in rows if r["env"] == "3m"]
    assert len(untestable) == 1 and untestable[0]["verdict"] == "untestable"
    assert (untestable[0]["a"], untestable[0]["seeds_a"], untestable[0]["env_steps"]) == ("vbc_vdn", 2, 100)
    assert all(r["verdict"] != "untestable" for r in rows if r["env"] == "2s3z")
    text = claims.markdown(rows, claims.ClaimsArgs(last=1))
    assert "*3m* (100 steps): no claim can be tested with runs of VBC+VDN only" in text
    assert "*2s3z* (200 steps; " in text


def test_claim_verdicts_by_sign_and_significance():
    assert claims.verdict(0.1, 0.01, 0.05) == "holds"
    assert claims.verdict(0.1, 0.2, 0.05) == "leans"
    assert claims.verdict(0.1, float("nan"), 0.05) == "leans"  # no spread: no test
    one = claims.compare("MMM", "3 VBC matches FC", "vbc_vdn", np.array([0.9]), "fc", np.array([0.1, 0.2]), 0.05)
    assert one["verdict"] == claims.UNTESTED  # one seed a side: no verdict, not even a lean
    assert claims.verdict(-0.1, 0.2, 0.05) == "leans against"
    # Claim 3 is non-inferiority: 4 points below FC, by little spread, is shown within the 10-point
    # margin though it is significantly below FC; 50 points below fails.
    fc = np.array([0.80, 0.81, 0.82])
    close = claims.compare("MMM", "3 VBC matches FC", "vbc_vdn", np.array([0.76, 0.77, 0.78]), "fc", fc, 0.05, 0.1)
    assert claims.welch_p(np.array([0.76, 0.77, 0.78]), fc) < 0.05 and close["verdict"] == "holds"
    far = claims.compare("MMM", "3 VBC matches FC", "vbc_vdn", np.array([0.30, 0.31, 0.32]), "fc", fc, 0.05, 0.1)
    assert far["verdict"] == "fails"
    assert claims.verdict(-0.1, 0.01, 0.05) == "fails"
    assert math.isnan(claims.welch_p(np.array([0.5]), np.array([0.1, 0.2])))


def test_claims_of_a_missing_metric_or_no_runs_are_clear_errors(claim_grid, tmp_path):
    with pytest.raises(ValueError, match="--match-margin must be >= 0"):
        claims.claims(claims.ClaimsArgs(runs=(str(claim_grid),), match_margin=-0.1))
    with pytest.raises(ValueError, match="metric 'distance' is not in the metrics.csv"):
        claims.claims(claims.ClaimsArgs(runs=(str(claim_grid),), metric="distance"))
    with pytest.raises(ValueError, match="no run folders found"):
        claims.claims(claims.ClaimsArgs(runs=(str(tmp_path / "empty"),)))


# ----------------------------------------------------------------------------- figures of trained models

@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """Short real 3m runs: VBC (with its protocol) and FC (always talking)."""
    root = tmp_path_factory.mktemp("models")
    paths = {}
    for comm in ("vbc", "full"):
        run_dir = vbc.train(vbc.Args(env="3m", comm=comm, total_timesteps=400, eval_interval=400, eval_episodes=4,
                                     num_envs=4, batch_size=4, train_every_episodes=2, run_dir=str(root), seed=2))
        paths[comm] = os.path.join(run_dir, "model.pt")
    return paths


def test_beta_over_an_episode_is_g_over_r_at_each_step(models, tmp_path):
    args = plot_beta_episode.BetaEpisodeArgs(models=(models["full"], models["vbc"]), out=str(tmp_path / "b"),
                                             episodes=8)
    rows = plot_beta_episode.curves(args)
    full = [r for r in rows if r["method"] == "fc"]
    # Everyone is alive at the first step, and everyone talks to everyone: g_1 = R.
    assert full[0]["step"] == 1 and full[0]["episodes"] == 8 and full[0]["mean"] == full[0]["low"] == 1.0
    assert all(0.0 <= r["mean"] <= 1.0 for r in rows) and all(r["episodes"] >= args.min_episodes for r in rows)
    fractions, _ = plot_beta_episode.communication_by_step(models["vbc"], 8, seed=args.seed)
    for r in (r for r in rows if r["method"] == "vbc_vdn"):  # the curve is the running episodes' mean
        assert r["mean"] == pytest.approx(np.nanmean(fractions[:, r["step"] - 1]))
    plot_beta_episode.plot(rows, args.out)
    assert os.path.getsize(args.out + ".png") > 0


def test_battle_render_draws_who_talks(models, tmp_path):
    def comm_pixels(path):
        frames = []
        with Image.open(path) as gif:
            for k in range(gif.n_frames):
                gif.seek(k)
                frames.append(np.asarray(gif.convert("RGB")))
        return frames, [int((np.abs(f.astype(int) - COMM).sum(-1) < 30).sum()) for f in frames]

    out = str(tmp_path / "full")
    result = render_battles.render(render_battles.RenderArgs(model=models["full"], out=out, panels=3))
    frames, talking = comm_pixels(out + ".gif")
    assert len(frames) == result["steps"] and talking[0] > 0  # all three marines talk at step 1
    strip = Image.open(out + ".png")
    assert strip.size[0] > 3 * frames[0].shape[1]  # three panels side by side
    run_dir = vbc.train(vbc.Args(env="signal", total_timesteps=64, eval_interval=64, eval_episodes=2,
                                 num_envs=2, batch_size=2, run_dir=str(tmp_path), seed=1))
    with pytest.raises(ValueError, match="only combat scenarios can be rendered"):
        render_battles.render(render_battles.RenderArgs(model=os.path.join(run_dir, "model.pt"), out=out))


def test_pareto_front_marks_the_undominated_settings():
    win = np.array([0.9, 0.9, 0.5, 0.95, 0.4])
    beta = np.array([0.1, 0.2, 0.05, 0.9, 0.05])
    # 0.9 at 0.2 is beaten by 0.9 at 0.1; 0.4 at 0.05 by 0.5 at 0.05
    assert list(tradeoff.pareto_front(win, beta)) == [True, False, True, True, False]


def test_recommended_thresholds_are_the_cheapest_within_tolerance_of_the_best():
    inf = math.inf
    rows = [{"delta1": inf, "delta2": -inf, "win_rate": 1.0, "beta": 0.9},  # full: not a threshold setting
            {"delta1": 0.1, "delta2": 1e-3, "win_rate": 0.90, "beta": 0.30},  # the best finite setting
            {"delta1": 0.1, "delta2": 1e-2, "win_rate": 0.88, "beta": 0.10},
            {"delta1": 0.03, "delta2": 1e-2, "win_rate": 0.80, "beta": 0.05},
            {"delta1": -inf, "delta2": inf, "win_rate": 0.85, "beta": 0.0}]  # none: not either
    # One standard error of 0.9 over 100 battles is 0.03: 0.88 is within it, 0.80 is not.
    assert tradeoff.recommend(rows, episodes=100) == 2
    assert tradeoff.recommend(rows, episodes=100, tolerance=0.1) == 3
    assert tradeoff.recommend(rows, episodes=100, tolerance=0.0) == 1
    with pytest.raises(ValueError, match="finite thresholds"):
        tradeoff.recommend([rows[0], rows[4]], episodes=100)


def test_where_no_setting_wins_the_return_decides_within_its_standard_error():
    inf = math.inf
    rows = [{"delta1": inf, "delta2": -inf, "win_rate": 0.0, "return": 9.0, "return_se": 0.1, "beta": 0.9},
            {"delta1": 0.1, "delta2": 1e-3, "win_rate": 0.0, "return": 6.0, "return_se": 0.5, "beta": 0.30},
            {"delta1": 0.1, "delta2": 1e-2, "win_rate": 0.0, "return": 5.6, "return_se": 0.4, "beta": 0.10},
            {"delta1": 0.03, "delta2": 1e-2, "win_rate": 0.0, "return": 5.0, "return_se": 0.4, "beta": 0.05}]
    # The best finite return is 6.0 +- 0.5: 5.6 is within it, 5.0 is not (full communication is no candidate).
    assert tradeoff.recommend(rows, episodes=100) == 2


def test_tradeoff_sweep_includes_both_ends_and_the_runs_own_thresholds(models, tmp_path):
    # A grid of one setting that is not 3m's default pair (0.1 / 1e-3), so the run's own is a fourth row.
    rows, run_args = tradeoff.sweep(tradeoff.TradeoffArgs(checkpoint=models["vbc"], delta1=(0.2,), delta2=(5e-3,),
                                                          episodes=4))
    assert run_args.exp_name == "vbc_vdn" and (run_args.delta1, run_args.delta2) == (0.1, 1e-3)
    assert len(rows) == 4
    full = next(r for r in rows if r["delta1"] == math.inf)
    silent = next(r for r in rows if r["delta1"] == -math.inf)
    # Everyone talks when asked by everyone (only the dead stay silent): the most beta of all settings.
    assert silent["beta"] == 0.0 and full["beta"] == max(r["beta"] for r in rows) > 0.0
    assert sum(r["own"] for r in rows) == 1
    assert any(r["pareto"] for r in rows)
    chosen = [r for r in rows if r["recommended"]]
    assert len(chosen) == 1 and math.isfinite(chosen[0]["delta1"]) and math.isfinite(chosen[0]["delta2"])
    tradeoff.plot(rows, "test", str(tmp_path / "t"))
    # Own thresholds already in the grid are played once, not twice.
    rows, _ = tradeoff.sweep(tradeoff.TradeoffArgs(checkpoint=models["vbc"], delta1=(0.2, run_args.delta1),
                                                   delta2=(run_args.delta2,), episodes=4))
    assert len(rows) == 4 and sum(r["own"] for r in rows) == 1
    with pytest.raises(ValueError, match="the trade-off needs a VBC model"):
        tradeoff.sweep(tradeoff.TradeoffArgs(checkpoint=models["full"]))
    with pytest.raises(ValueError, match="--tolerance must be >= 0"):
        tradeoff.sweep(tradeoff.TradeoffArgs(checkpoint=models["vbc"], tolerance=-0.1))


def test_tradeoff_sweeps_on_other_env_options_when_asked(models):
    # One step per battle: nobody can win, whatever is said.
    rows, _ = tradeoff.sweep(tradeoff.TradeoffArgs(checkpoint=models["vbc"], delta1=(0.2,), delta2=(5e-3,),
                                                   episodes=4, env_kwargs='{"episode_limit": 1}'))
    assert len(rows) == 4 and all(r["win_rate"] == 0.0 for r in rows)
    with pytest.raises(ValueError, match="unknown option 'terain' for env '3m'"):
        tradeoff.sweep(tradeoff.TradeoffArgs(checkpoint=models["vbc"], env_kwargs='{"terain": false}'))


def test_rows_with_other_keys_share_one_csv(tmp_path):
    write_rows([{"env": "navigation", "distance": 0.4}, {"env": "predator_prey", "catches": 3.0}],
               str(tmp_path / "t.csv"))
    assert list(csv.DictReader(open(tmp_path / "t.csv"))) == [
        {"env": "navigation", "distance": "0.4", "catches": ""},
        {"env": "predator_prey", "distance": "", "catches": "3.0"}]


def test_compare_runs_reads_learning_per_step_and_time_to_a_win_rate(tmp_path):
    from eval import compare_runs

    steps = [0, 100, 200, 300]
    for seed, (wins, minutes) in enumerate([([0.0, 0.5, 0.8, 0.9], 3.0), ([0.0, 0.9, 0.7, 0.7], 3.0)], start=1):
        make_run(tmp_path / "old", "3m", "vdn", seed, steps,
                 {"win_rate": wins, "wall_time": [60 * minutes * k for k in range(4)], "steps_per_second": [0, 10] * 2})
    for seed, wins in enumerate([[0.0, 0.8, 0.8, 0.8], [0.1, 0.2, 0.3, 0.6]], start=1):
        make_run(tmp_path / "new", "3m", "vdn", seed, steps,
                 {"win_rate": wins, "wall_time": [30.0 * k for k in range(4)], "steps_per_second": [0, 20] * 2})
    args = compare_runs.CompareArgs(before=(str(tmp_path / "old"),), after=(str(tmp_path / "new"),), method="vdn",
                                    envs=("3m",), last=2, out=str(tmp_path / "cmp"))
    before, after = compare_runs.compare(args, compare_runs.chosen_runs(args))
    assert before["final_win_rates"] == "0.850 0.700" and before["final_mean"] == pytest.approx(0.775)
    assert after["final_mean"] == pytest.approx((0.8 + 0.45) / 2)
    assert before["welch_p"] == pytest.approx(stats.ttest_ind([0.85, 0.7], [0.8, 0.45], equal_var=False).pvalue)
    # First 80%: old seeds at steps 200 and 100 (minutes 6 and 3), new seed 1 at 100 (0.5 min), seed 2 never.
    assert (before["reached"], before["median_steps_to_reach"], before["median_minutes_to_reach"]) == (2, 150, 4.5)
    assert (after["reached"], after["median_steps_to_reach"], after["median_minutes_to_reach"]) == (1, 100, 0.5)
    assert after["steps_per_second"] == 20
    compare_runs.plot(args, compare_runs.chosen_runs(args))
    assert os.path.getsize(tmp_path / "cmp.png") > 0
    make_run(tmp_path / "more", "3m", "vdn", 3, steps, {"win_rate": [0.0, 0.0, 1.0, 1.0],
                                                       "wall_time": [0.0] * 4, "steps_per_second": [0.0] * 4})
    both = compare_runs.CompareArgs(before=(str(tmp_path / "old"), str(tmp_path / "more")), after=args.after,
                                    method="vdn", envs=("3m",), last=2)
    from_two_folders = compare_runs.compare(both, compare_runs.chosen_runs(both))[0]
    assert from_two_folders["final_win_rates"] == "0.850 0.700 1.000"
    with pytest.raises(ValueError, match="no vdn runs on 2s3z in"):
        compare_runs.chosen_runs(compare_runs.CompareArgs(before=(str(tmp_path / "old"),),
                                                          after=(str(tmp_path / "new"),), method="vdn", envs=("2s3z",)))


def test_a_sensitivity_table_compares_each_setting_with_the_reference(tmp_path):
    from eval import sensitivity

    for name, lam, wins in (("x0", 0.0, [0.2, 0.3, 0.25]), ("x1", 2.0, [0.6, 0.7, 0.65])):
        for seed, win in enumerate(wins, start=1):
            path = make_run(tmp_path / name, "3m", "vbc_vdn", seed, [0, 100], {"win_rate": [0.0, 0.0]},
                            test={"win_rate": win, "beta": 0.1 * seed})
            args = json.load(open(os.path.join(path, "args.json")))
            json.dump({**args, "lambda_var": lam}, open(os.path.join(path, "args.json"), "w"))
    args = sensitivity.SensitivityArgs(sets=(f"x0={tmp_path / 'x0'}", f"x1={tmp_path / 'x1'}"), reference="x1",
                                       out=str(tmp_path / "lambda"))
    rows = {r["set"]: r for r in sensitivity.table(args)}
    assert rows["x0"]["win_rate"] == pytest.approx(0.25) and rows["x1"]["win_rate"] == pytest.approx(0.65)
    assert rows["x0"]["lambda_var"] == "0" and rows["x1"]["beta"] == pytest.approx(0.2)
    assert rows["x0"]["welch_p_vs_reference"] == pytest.approx(
        claims.welch_p(np.array([0.2, 0.3, 0.25]), np.array([0.6, 0.7, 0.65])))
    assert math.isnan(rows["x1"]["welch_p_vs_reference"])
    assert "| 3m | x0 | 0 | 3 | 100 | 25.0% ± " in sensitivity.markdown(list(rows.values()), args)
    with pytest.raises(ValueError, match="--reference 'x2' is not one of the sets: x0, x1"):
        sensitivity.table(dataclasses.replace(args, reference="x2"))
