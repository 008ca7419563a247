"""scripts/: the documented figure command remakes every kind of file the committed grid holds, here
on a small grid: short real 3m runs of VBC+VDN and VBC+QMIX (navigation and predator-prey are left
out with MPE=0; their tables are tests/test_figures.py's)."""

import os
import subprocess

import pytest

import vbc

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(REPO, "scripts")


@pytest.fixture(scope="module")
def small_grid(tmp_path_factory):
    """The grid's run folder shrunk to 3m and seed 1 of each VBC variant, what the figures of single
    models need."""
    root = tmp_path_factory.mktemp("small_grid") / "runs"
    for mixer in ("vdn", "qmix"):
        vbc.train(vbc.Args(env="3m", mixer=mixer, total_timesteps=400, eval_interval=200, eval_episodes=4, num_envs=4,
                           batch_size=4, train_every_episodes=2, run_dir=str(root), seed=1))
    return root


def committed_grid_files(maps_left_out):
    names = os.listdir(os.path.join(REPO, "results", "grid"))
    return {n for n in names if n != "runs" and not any(m in n for m in maps_left_out)}


def test_make_figures_remakes_the_grids_files_from_its_run_folders(small_grid, tmp_path):
    out = tmp_path / "figures"
    environment = {**os.environ, "RUNS": str(small_grid), "OUT": str(out), "COMBAT": "3m", "MPE": "0",
                   "OMP_NUM_THREADS": "1"}
    done = subprocess.run(["bash", os.path.join(SCRIPTS, "make_figures.sh"), "grid"], env=environment,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    # Every kind of file committed in results/grid/ (those of the scenarios left out aside), none
    # missing, none more.
    assert set(os.listdir(out)) == committed_grid_files(("3s_vs_4z", "2s3z", "navigation", "mpe"))
    assert all(os.path.getsize(out / name) > 0 for name in os.listdir(out))


def test_the_drivers_refuse_a_variant_they_do_not_know():
    for script in ("make_figures.sh", "run_grid.sh"):
        done = subprocess.run(["bash", os.path.join(SCRIPTS, script), "nonsense"], capture_output=True, text=True)
        assert done.returncode == 2 and "usage: bash scripts/" in done.stderr


# What the paper's report draws from a map's runs: every method's figures and tables, Figure 3 of its
# seed-1 models, the cost. (The particle worlds' table is tests/test_figures.py's.)
PAPER_FILES = {"win_rate", "beta_curves", "aggregate", "beta_table", "beta_table_fixed", "claims", "calibration",
               "equal_beta", "pareto", "robustness", "cost", "beta_episode_3m", "battle_3m", "headline"}
SMALL = {"CALIBRATE_ARGS": "--delta1 0.1 1 --delta2 1e-3 1e-2 --validation-episodes 4 --test-episodes 4",
         "ROBUSTNESS_ARGS": "--episodes 4"}


def test_the_paper_report_is_drawn_from_the_maps_runs(tmp_path):
    root = tmp_path / "runs"
    for method in vbc.METHODS:
        vbc.train(vbc.Args(env="3m", comm=method.comm, mixer=method.mixer, exp_name=method.name, total_timesteps=200,
                           eval_interval=200, eval_episodes=4, test_episodes=4, num_envs=4, batch_size=4,
                           train_every_episodes=2, run_dir=str(root), seed=1))
    out = tmp_path / "paper"
    environment = {**os.environ, "RUNS": str(root), "OUT": str(out), "MAPS": "3m", "OMP_NUM_THREADS": "1", **SMALL}
    done = subprocess.run(["bash", os.path.join(SCRIPTS, "make_figures.sh"), "paper"], env=environment,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    made = {name.split(".")[0] for name in os.listdir(out)}
    assert PAPER_FILES <= made, PAPER_FILES - made
    assert all(os.path.getsize(out / name) > 0 for name in os.listdir(out))
    # Each VBC run now holds its calibration and its message-loss results, for a clone without models.
    for method in ("vbc_vdn", "vbc_qmix"):
        run = subprocess.run(["python", os.path.join(REPO, "eval", "runs.py"), "--runs", str(root), "3m", method, "1"],
                             capture_output=True, text=True).stdout.strip()
        assert {"calibration.json", "robustness.json"} <= set(os.listdir(run))
