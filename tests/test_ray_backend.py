"""The experiment runner on Ray (eval/ray_backend.py), on a 2-CPU Ray cluster started here on the
loopback: real signal-game runs, skip/resume/extend, a failing run, a killed worker, Ctrl-C."""

import contextlib
import csv
import glob
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import torch

import vbc
from eval import run_experiments
from eval.runs import find_runs

pytestmark = pytest.mark.ray

# A signal-game run of a few seconds (tests/test_run_files.py's tiny settings).
TINY = "--eval-interval 100 --eval-episodes 4 --num-envs 2 --batch-size 2 --train-every-episodes 1 --test-episodes 8"
VOLATILE = ("wall_time", "steps_per_second")


@pytest.fixture(scope="module")
def cluster():
    with pytest.MonkeyPatch.context() as patch:
        # Ray's single-machine mode: every Ray process on 127.0.0.1, no traffic off the loopback.
        patch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        patch.setenv("RAY_USAGE_STATS_ENABLED", "0")
        ray = pytest.importorskip("ray")
        from eval import ray_backend

        ray.init(num_cpus=2, include_dashboard=False, runtime_env=ray_backend.code_env())
        yield ray
        ray.shutdown()


def grid(tmp_path, **overrides) -> run_experiments.RunnerArgs:
    settings = dict(envs=("signal",), methods=("vbc_vdn", "vdn"), seeds=2, total_timesteps=200,
                    run_dir=str(tmp_path / "runs"), threads_per_run=1, vbc_args=TINY, backend="ray", poll_seconds=0.2)
    settings.update(overrides)
    return run_experiments.RunnerArgs(**settings)


def rows(folder: str) -> list[dict[str, str]]:
    """metrics.csv without the columns that depend on the machine's speed."""
    with open(os.path.join(folder, "metrics.csv"), newline="") as f:
        return [{k: v for k, v in row.items() if k not in VOLATILE} for row in csv.DictReader(f)]


@contextlib.contextmanager
def one_thread():
    """Torch on one thread, as the grid's runs (--threads-per-run 1): sums over more threads round otherwise."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def local_run(run_dir: str, method_flags: dict, **settings) -> str:
    """The same run as the grid's, trained here by vbc.train."""
    with one_thread():
        return vbc.train(vbc.Args(env="signal", eval_interval=100, eval_episodes=4, num_envs=2, batch_size=2,
                                  train_every_episodes=1, test_episodes=8, run_dir=run_dir, **method_flags,
                                  **settings))


def log_of(run_dir: str, name: str) -> str:
    with open(os.path.join(run_dir, "logs", name + ".log")) as f:
        return f.read()


def children(pid: int) -> list[int]:
    found = []
    for stat in glob.glob("/proc/[0-9]*/stat"):
        try:
            with open(stat) as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.split("/")[2]))
    return found


def gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie left to a PID 1 that does not reap
    except FileNotFoundError:
        return True


def wait_for(condition, seconds: float = 60.0, what: str = "") -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_a_grid_runs_on_ray_and_skips_resumes_and_extends_as_locally(cluster, tmp_path, capsys):
    args = grid(tmp_path)
    assert run_experiments.run_grid(grid(tmp_path, dry_run=True))["finished"] == []
    listed = capsys.readouterr().out
    assert "4 to start" in listed and "new    signal__vdn__2  $ python vbc.py --env signal" in listed
    assert not os.path.exists(args.run_dir)  # a dry run starts nothing

    outcome = run_experiments.run_grid(args)
    assert sorted(outcome["finished"]) == ["signal__vbc_vdn__1", "signal__vbc_vdn__2", "signal__vdn__1",
                                           "signal__vdn__2"] and not outcome["failed"]
    out = capsys.readouterr().out
    assert "signal__vdn__2 finished: step       200" in out and "final test: win" in out
    runs = find_runs(args.run_dir)
    assert [(r.method, r.seed, r.env_steps, r.tested) for r in runs] == \
        [("vbc_vdn", 1, 200, True), ("vbc_vdn", 2, 200, True), ("vdn", 1, 200, True), ("vdn", 2, 200, True)]
    # The same command as the local backend's: the same metrics as vbc.py run here.
    local = local_run(str(tmp_path / "local"), {"comm": "vbc", "mixer": "vdn"}, seed=1, total_timesteps=200)
    assert rows(runs[0].path) == rows(local)

    logs = {r.seed: log_of(args.run_dir, f"signal__vdn__{r.seed}") for r in runs if r.method == "vdn"}
    assert run_experiments.run_grid(args)["skipped"] == [j.name for j in run_experiments.plan(args)]
    assert {seed: log_of(args.run_dir, f"signal__vdn__{seed}") for seed in logs} == logs  # nothing ran

    # A larger budget extends finished runs from their checkpoints, in their folders.
    extended = run_experiments.run_grid(grid(tmp_path, methods=("vdn",), total_timesteps=300))
    assert sorted(extended["finished"]) == ["signal__vdn__1", "signal__vdn__2"]
    for run in find_runs(args.run_dir):
        assert [int(r["env_steps"]) for r in rows(run.path)] == ([0, 100, 200, 300] if run.method == "vdn" else
                                                                  [0, 100, 200])
        assert run.path in {r.path for r in runs}
    log = log_of(args.run_dir, "signal__vdn__1")
    assert log.count("# attempt") == 2 and "resume from the checkpoint at step 200" in log


def test_a_failing_run_is_reported_with_its_logs_last_lines_and_not_retried(cluster, tmp_path, capsys):
    failing = f"{sys.executable} -c \"import sys; print('no battle here'); sys.exit(3)\""
    args = grid(tmp_path, methods=("fc",), seeds=1, command=failing)
    assert run_experiments.run_grid(args) == {"skipped": [], "finished": [], "failed": ["signal__fc__1"]}
    out = capsys.readouterr().out
    assert "signal__fc__1 failed (exit 3); its log ends:" in out and "no battle here" in out
    assert log_of(args.run_dir, "signal__fc__1").count("# attempt") == 1


def test_a_run_whose_process_is_killed_each_time_is_retried_then_reported(cluster, tmp_path, capsys):
    dying = f"{sys.executable} -c \"import os; print('going', flush=True); os.kill(os.getpid(), 9)\""
    args = grid(tmp_path, methods=("fc",), seeds=1, command=dying, max_retries=1)
    assert run_experiments.run_grid(args)["failed"] == ["signal__fc__1"]
    out = capsys.readouterr().out
    assert "signal__fc__1 failed after its retries (ChildKilled: signal__fc__1: vbc.py was killed by signal 9)" in out
    assert "going" in out.split("its log ends:")[1]
    assert log_of(args.run_dir, "signal__fc__1").count("# attempt") == 2  # the first and its one retry


def test_a_killed_worker_is_retried_and_its_run_resumes_from_the_last_synced_checkpoint(cluster, tmp_path):
    # --sync-files: the run works in its own scratch folder and sends its files to --run-dir.
    total, scratch = 1000, tmp_path / "scratch"
    args = grid(tmp_path, methods=("vdn",), seeds=1, total_timesteps=total, sync_files=True, scratch_dir=str(scratch))
    result = {}
    runner = threading.Thread(target=lambda: result.update(run_experiments.run_grid(args)))
    runner.start()
    scratch_log = scratch / "signal__vdn__1.log"

    def scratch_folder():
        found = glob.glob(str(scratch / "signal__vdn__1" / "signal__vdn__1__*"))
        return found[0] if found else None

    wait_for(lambda: scratch_folder() and os.path.exists(os.path.join(scratch_folder(), "metrics.csv"))
             and len(rows(scratch_folder())) >= 3, what="two evaluations after the first")
    worker = int(scratch_log.read_text().split("(worker pid ")[1].split(")")[0])
    (child,) = children(worker)
    os.kill(child, signal.SIGSTOP)  # vbc.py holds still: the checkpoint the retry must resume from is known
    local = scratch_folder()
    head = os.path.join(args.run_dir, os.path.basename(local))

    def synced():
        return all(os.path.exists(os.path.join(head, name)) and
                   open(os.path.join(head, name), "rb").read() == open(os.path.join(local, name), "rb").read()
                   for name in ("checkpoint.pt", "args.json"))

    wait_for(synced, what="the last checkpoint in --run-dir")
    resumed_at = vbc.load_checkpoint(os.path.join(head, "checkpoint.pt"))["progress"]["env_steps"]
    os.kill(worker, signal.SIGKILL)  # the node's worker dies; vbc.py dies with it
    runner.join(timeout=120)
    assert not runner.is_alive() and result == {"skipped": [], "finished": ["signal__vdn__1"], "failed": []}
    assert gone(child)

    log = log_of(args.run_dir, "signal__vdn__1")
    assert log.count("# attempt") == 2 and f"attempt 2 on {os.uname().nodename}" in log
    assert f"resume from the checkpoint at step {resumed_at}" in log and "--resume" in log.split("# attempt 2")[1]
    (run,) = find_runs(args.run_dir)
    assert run.path == head and run.tested
    assert [int(r["env_steps"]) for r in rows(head)] == list(range(0, total + 1, 100))  # none lost, none repeated
    # The same rows, and the same final test, as an uninterrupted run's.
    reference = local_run(str(tmp_path / "reference"), {"comm": "none", "mixer": "vdn"}, seed=1,
                          total_timesteps=total)
    assert rows(head) == rows(reference)
    assert json.load(open(os.path.join(head, "test.json"))) == json.load(open(os.path.join(reference, "test.json")))
    with open(os.path.join(head, "test.json")) as f, open(os.path.join(reference, "test.json")) as g:
        assert json.load(f) == json.load(g)
    assert not os.path.exists(scratch / "signal__vdn__1")  # the scratch copy goes once --run-dir has all


def test_ctrl_c_stops_the_runs_with_their_checkpoints_and_the_same_command_finishes_the_grid(cluster, tmp_path):
    # Runs of some 10 s, long enough that neither finishes in the seconds Ctrl-C takes to reach it through Ray.
    total = 8000
    args = grid(tmp_path, methods=("vdn",), total_timesteps=total)
    cli = [sys.executable, run_experiments.__file__, "--backend", "ray", "--address",
           cluster.get_runtime_context().gcs_address, "--envs", "signal", "--methods", "vdn", "--seeds", "2",
           "--total-timesteps", str(total), "--run-dir", args.run_dir, f"--vbc-args={TINY}", "--poll-seconds", "0.2"]
    command = subprocess.Popen(cli, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def both_going():
        runs = find_runs(args.run_dir)
        return len(runs) == 2 and all(r.file("checkpoint.pt") and len(r.metrics["env_steps"]) >= 2 for r in runs)

    wait_for(lambda: both_going() or command.poll() is not None, seconds=90, what="both runs going")
    assert command.poll() is None, command.communicate()[0]
    workers = [int(log_of(args.run_dir, f"signal__vdn__{seed}").split("(worker pid ")[1].split(")")[0])
               for seed in (1, 2)]
    vbc_processes = [pid for worker in workers for pid in children(worker)]
    command.send_signal(signal.SIGINT)
    output, _ = command.communicate(timeout=120)
    assert "interrupted: the runs keep their checkpoints; the same command resumes them" in output, output
    assert "Traceback" not in output
    assert len(vbc_processes) == 2 and all(gone(pid) for pid in vbc_processes)
    for seed in (1, 2):  # stopped as by Ctrl-C, not killed
        assert "interrupted: `python vbc.py --resume" in log_of(args.run_dir, f"signal__vdn__{seed}"), output
    cut = {r.seed: r.env_steps for r in find_runs(args.run_dir)}
    assert all(0 < steps < total for steps in cut.values())

    outcome = run_experiments.run_grid(args)
    assert sorted(outcome["finished"]) == ["signal__vdn__1", "signal__vdn__2"]
    for run in find_runs(args.run_dir):
        assert [int(r["env_steps"]) for r in rows(run.path)] == list(range(0, total + 1, 100)) and run.tested


def test_each_run_asks_for_its_threads_and_a_gpu_with_cuda(tmp_path):
    ray_backend = pytest.importorskip("eval.ray_backend")
    assert ray_backend.worker_options(grid(tmp_path, threads_per_run=4)) == \
        {"num_cpus": 4, "num_gpus": 0, "max_restarts": 3, "max_task_retries": 3}
    assert ray_backend.worker_options(grid(tmp_path, vbc_args="--cuda --eval-interval 100"))["num_gpus"] == 1


def test_the_example_cluster_file_is_one_ray_up_accepts():
    pytest.importorskip("ray")
    import yaml
    from ray.autoscaler._private.util import prepare_config, validate_config

    with open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts",
                           "ray_cluster_aws.yaml")) as f:
        config = yaml.safe_load(f)
    validate_config(prepare_config(config))  # Ray's own schema, as `ray up` checks it
    assert any("pip install -q -r requirements.txt" in c for c in config["setup_commands"])
