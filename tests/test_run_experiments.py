"""The experiment runner's plan, skip and resume, on a fake training command."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

import vbc
from eval import run_experiments
from eval.runs import METHODS, find_runs

# A stand-in for vbc.py: the same flags and run-folder layout, a metrics row every 100 steps, a
# checkpoint file after each, and it dies at FAKE_DIE_AT="method:seed:step" to test resuming.
FAKE_VBC = r'''
import argparse, json, os, signal, sys, time
p = argparse.ArgumentParser()
for flag in ("--env", "--exp-name", "--run-dir", "--resume", "--comm", "--mixer", "--eval-interval", "--env-kwargs"):
    p.add_argument(flag)
p.add_argument("--seed", type=int)
p.add_argument("--total-timesteps", type=int)
a = p.parse_args()


def stop(signum, frame):  # takes FAKE_SECONDS_TO_STOP to stop, as a real run may
    time.sleep(float(os.environ.get("FAKE_SECONDS_TO_STOP", "0")))
    sys.exit(143)


signal.signal(signal.SIGTERM, stop)
with open(os.environ["FAKE_CALLS"], "a") as f:
    f.write(json.dumps({"argv": sys.argv[1:], "threads": os.environ.get("OMP_NUM_THREADS"), "pid": os.getpid()}) + "\n")
if a.resume:
    path = os.path.dirname(a.resume)
    saved = json.load(open(os.path.join(path, "args.json")))
    step = int(open(a.resume).read())
else:
    saved = {"env": a.env, "exp_name": a.exp_name, "seed": a.seed, "env_kwargs": a.env_kwargs or "{}",
             "comm": a.comm, "mixer": a.mixer, "test_episodes": int(os.environ.get("FAKE_TEST_EPISODES", "0"))}
    path = os.path.join(a.run_dir, f"{a.env}__{a.exp_name}__{a.seed}__{time.time_ns()}")
    os.makedirs(path)
    open(os.path.join(path, "metrics.csv"), "w").write("env_steps,win_rate,beta\n")
    step = -100
json.dump(saved, open(os.path.join(path, "args.json"), "w"))
die = os.environ.get("FAKE_DIE_AT", "::").split(":")
while step < a.total_timesteps:
    step += 100
    time.sleep(float(os.environ.get("FAKE_SECONDS_PER_ROW", "0")))
    open(os.path.join(path, "metrics.csv"), "a").write(f"{step},0.5,0.1\n")
    open(os.path.join(path, "checkpoint.pt"), "w").write(str(step))
    if [saved["exp_name"], str(saved["seed"]), str(step)] == die:
        sys.exit(3)
if saved["test_episodes"] and os.environ.get("FAKE_DIE_IN_TEST") != f"{saved['exp_name']}:{saved['seed']}":
    json.dump({"env_steps": step, "episodes": saved["test_episodes"]}, open(os.path.join(path, "test.json"), "w"))
'''


@pytest.fixture
def fake(tmp_path, monkeypatch):
    script = tmp_path / "fake_vbc.py"
    script.write_text(FAKE_VBC)
    calls = tmp_path / "calls.jsonl"
    monkeypatch.setenv("FAKE_CALLS", str(calls))

    def runner(**overrides):
        settings = dict(envs=("3m",), methods=("vbc_vdn", "vdn"), seeds=2, total_timesteps=300,
                        run_dir=str(tmp_path / "runs"), jobs=2, threads_per_run=1, poll_seconds=0.05,
                        command=f"{sys.executable} {script}")
        settings.update(overrides)
        return run_experiments.RunnerArgs(**settings)

    def read_calls():
        if not calls.exists():
            return []
        lines = [json.loads(line) for line in calls.read_text().splitlines()]
        calls.unlink()
        return lines

    return runner, read_calls


def test_a_grid_runs_each_method_with_its_flags(fake):
    runner, calls = fake
    outcome = run_experiments.run_grid(runner())
    assert sorted(outcome["finished"]) == ["3m__vbc_vdn__1", "3m__vbc_vdn__2", "3m__vdn__1", "3m__vdn__2"]
    made = calls()
    assert len(made) == 4 and all(c["threads"] == "1" for c in made)
    vdn = next(c["argv"] for c in made if "vdn" == c["argv"][c["argv"].index("--exp-name") + 1])
    assert vdn[vdn.index("--comm") + 1] == "none" and vdn[vdn.index("--mixer") + 1] == "vdn"
    assert [(r.method, r.seed, r.env_steps) for r in find_runs(runner().run_dir)] == \
        [("vbc_vdn", 1, 300), ("vbc_vdn", 2, 300), ("vdn", 1, 300), ("vdn", 2, 300)]


def test_finished_runs_are_skipped_and_cut_ones_resumed(fake, monkeypatch):
    runner, calls = fake
    monkeypatch.setenv("FAKE_DIE_AT", "vdn:2:100")
    outcome = run_experiments.run_grid(runner())
    assert outcome["failed"] == ["3m__vdn__2"] and len(outcome["finished"]) == 3
    calls()
    monkeypatch.delenv("FAKE_DIE_AT")

    statuses = {j.name: j.status for j in run_experiments.plan(runner())}
    assert statuses == {"3m__vbc_vdn__1": "done", "3m__vbc_vdn__2": "done", "3m__vdn__1": "done",
                        "3m__vdn__2": "resume"}
    outcome = run_experiments.run_grid(runner())
    assert outcome == {"skipped": ["3m__vbc_vdn__1", "3m__vdn__1", "3m__vbc_vdn__2"], "finished": ["3m__vdn__2"],
                       "failed": []}
    (resumed,) = calls()
    assert "--resume" in resumed["argv"] and "--env" not in resumed["argv"]
    (run,) = [r for r in find_runs(runner().run_dir) if r.key == ("3m", "vdn", 2)]
    assert list(run.metrics["env_steps"]) == [0, 100, 200, 300]  # nothing repeated, nothing lost

    assert run_experiments.run_grid(runner())["skipped"] and calls() == []  # all done: nothing runs
    # A larger budget extends every run from its checkpoint.
    extended = run_experiments.plan(runner(total_timesteps=500))
    assert {j.status for j in extended} == {"resume"}
    assert not any("--resume-without-replay" in j.argv for j in extended)
    # ... and, when told, goes on where a run folder came without its replay files.
    assert all(j.argv[-1] == "--resume-without-replay"
               for j in run_experiments.plan(runner(total_timesteps=500, resume_without_replay=True)))


def test_runs_start_seed_by_seed(fake):
    """Every method's seed 1 before any seed 2: a grid stopped part-way leaves the methods level."""
    runner, _ = fake
    names = [j.name for j in run_experiments.plan(runner())]
    assert names == ["3m__vbc_vdn__1", "3m__vdn__1", "3m__vbc_vdn__2", "3m__vdn__2"]


def test_extra_vbc_flags_reach_new_runs(fake):
    runner, calls = fake
    run_experiments.run_grid(runner(methods=("fc",), seeds=1, vbc_args="--eval-interval 100"))
    (call,) = calls()
    assert call["argv"][-2:] == ["--eval-interval", "100"]


def test_runs_with_env_options_are_found_again_and_kept_apart(fake):
    runner, calls = fake
    options = """--env-kwargs='{"auto_acquire": false}'"""
    assert not run_experiments.run_grid(runner(vbc_args=options, seeds=1))["failed"]
    calls()
    # The same grid again: done, not started over; without the option: another experiment, which
    # the option at its default value names too.
    assert {j.status for j in run_experiments.plan(runner(vbc_args=options, seeds=1))} == {"done"}
    assert {j.status for j in run_experiments.plan(runner(seeds=1))} == {"new"}
    at_default = """--env-kwargs='{"auto_acquire": true}'"""
    assert [j.run_env for j in run_experiments.plan(runner(vbc_args=at_default, seeds=1))] == \
        [j.run_env for j in run_experiments.plan(runner(seeds=1))]
    assert {j.status for j in run_experiments.plan(runner(vbc_args=options, seeds=1, total_timesteps=500))} == \
        {"resume"}
    assert run_experiments.steps_reached(runner(vbc_args=options, seeds=1),
                                         run_experiments.plan(runner(vbc_args=options, seeds=1))) == 2 * 300


@pytest.mark.parametrize("overrides, message", [
    ({"methods": ("vbc", "fc")}, "unknown method.*vbc; known methods: " + ", ".join(METHODS)),
    ({"envs": ("4m",)}, "unknown env '4m'"),
    ({"seeds": 0}, "--seeds must be >= 1"),
    ({"jobs": 0}, "--jobs must be >= 1"),
    ({"sync_files": True}, "--sync-files: for --backend ray only"),
    ({"address": "auto", "scratch_dir": "/tmp"}, "--address, --scratch-dir: for --backend ray only"),
    ({"backend": "ray", "scratch_dir": "/tmp"}, "--scratch-dir is where --sync-files runs work"),
    ({"max_retries": -1}, "--max-retries must be >= 0"),
])
def test_bad_grids_are_clear_errors(fake, overrides, message):
    runner, _ = fake
    with pytest.raises(ValueError, match=message):
        run_experiments.plan(runner(**overrides))


def test_the_dry_run_starts_nothing(fake, capsys):
    runner, calls = fake
    run_experiments.run_grid(runner(dry_run=True))
    assert calls() == [] and not os.path.exists(os.path.join(runner().run_dir, "logs"))
    out = capsys.readouterr().out
    assert "new    3m__vdn__2" in out
    assert "3m: 4 runs, 1,200 env steps; no run of it measured a speed here" in out


@pytest.mark.parametrize("env_kwargs, measured", [
    ("{}", "3 runs"),
    # Only runs under another option: the scenario's cost is about the same, and the plan says whose it took.
    ('{"clock": "smaclite"}', "3 runs of 3m under other options")])
def test_the_dry_run_prints_the_hours_at_the_measured_speed(fake, tmp_path, capsys, env_kwargs, measured):
    runner, calls = fake
    run_experiments.run_grid(runner())  # 4 runs to 300 steps
    calls()
    speeds = tmp_path / "measured"  # runs that report their env steps/s, as vbc.py's metrics.csv does
    for seed, speed in enumerate((90.0, 100.0, 120.0), start=1):
        folder = speeds / f"3m__qmix__{seed}__0"
        folder.mkdir(parents=True)
        (folder / "args.json").write_text(json.dumps({"env": "3m", "exp_name": "qmix", "seed": seed,
                                                      "env_kwargs": env_kwargs}))
        (folder / "metrics.csv").write_text(f"env_steps,steps_per_second\n0,0\n100,{speed}\n")
    run_experiments.run_grid(runner(dry_run=True, total_timesteps=3_600_300, speed_from=(str(speeds),)))
    # 4 runs with 3,600,000 steps to go each, at the median 100 steps/s: 40 run-hours, 20 h two at a time.
    assert (f"3m: 4 runs, 14,400,000 env steps, at 100 env steps/s a run (median of {measured}): 40.0 run-hours, "
            "20.0 h of wall time") in capsys.readouterr().out


def test_each_method_s_flags_name_their_runs_after_it():
    # vbc.py names a run after its --comm/--mixer pair, and find_runs knows a run by that name.
    for method, flags in METHODS.items():
        comm, mixer = flags[flags.index("--comm") + 1], flags[flags.index("--mixer") + 1]
        assert vbc.method_name(comm, mixer) == method


def test_a_second_signal_does_not_cut_the_runners_cleanup_short(fake, tmp_path, monkeypatch):
    # `timeout -s INT` and `pkill -f` can both hit the runner, or Ctrl-C is pressed twice: the runs
    # must still be stopped and waited for, not left running without the runner.
    runner, _ = fake
    monkeypatch.setenv("FAKE_SECONDS_PER_ROW", "0.5")
    monkeypatch.setenv("FAKE_SECONDS_TO_STOP", "1")
    args = runner(total_timesteps=100_000)
    cli = [sys.executable, run_experiments.__file__, "--envs", "3m", "--methods", "vbc_vdn", "vdn", "--seeds", "1",
           "--total-timesteps", "100000", "--run-dir", args.run_dir, "--poll-seconds", "0.05",
           "--command", args.command]
    grid = subprocess.Popen(cli, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    calls_file, started, deadline = os.environ["FAKE_CALLS"], [], time.time() + 60
    while len(started) < 2 and time.time() < deadline:  # both runs going
        time.sleep(0.05)
        if os.path.exists(calls_file):
            started = [json.loads(line) for line in open(calls_file).read().splitlines()]
    assert len(started) == 2
    grid.send_signal(signal.SIGINT)
    time.sleep(0.3)  # the runs are still stopping
    grid.send_signal(signal.SIGINT)
    output, _ = grid.communicate(timeout=60)
    assert "interrupted: the runs keep their checkpoints" in output and "Traceback" not in output
    for run in started:
        with pytest.raises(ProcessLookupError):
            os.kill(run["pid"], 0)  # gone, not orphaned


def test_a_stop_request_only_notes_the_signal_and_wakes_the_loop():
    # The handler must not raise (an exception inside Popen.poll() can leave its lock taken and
    # hang the cleanup); it sets a flag that the loop's sleep sees within 0.1 s.
    stop = run_experiments.StopRequest()
    start = time.monotonic()
    stop.sleep(0.2)
    assert time.monotonic() - start >= 0.19
    assert stop(signal.SIGINT, None) is None and stop.requested
    start = time.monotonic()
    stop.sleep(30.0)
    assert time.monotonic() - start < 5.0  # at once: the request came first


def test_a_handled_stop_does_not_stop_the_next_grid(fake, monkeypatch):
    # The stop request is module state (main() installs it as the signal handler); once a grid has
    # stopped on it, a library caller's next run_grid in the same process must run, not stop at once.
    runner, _ = fake
    monkeypatch.setattr(run_experiments, "STOP", run_experiments.StopRequest())
    run_experiments.STOP(signal.SIGINT, None)
    with pytest.raises(SystemExit, match="interrupted"):
        run_experiments.run_grid(runner())
    assert not run_experiments.STOP.requested
    outcome = run_experiments.run_grid(runner())
    assert len(outcome["finished"]) == 4 and not outcome["failed"]
    assert all(run.env_steps == 300 for run in find_runs(runner().run_dir))


def test_a_run_killed_in_its_final_test_resumes_for_the_test(fake, monkeypatch):
    runner, calls = fake
    monkeypatch.setenv("FAKE_TEST_EPISODES", "256")
    monkeypatch.setenv("FAKE_DIE_IN_TEST", "vdn:1")
    run_experiments.run_grid(runner())
    calls()
    monkeypatch.delenv("FAKE_DIE_IN_TEST")
    statuses = {j.name: j.status for j in run_experiments.plan(runner())}
    assert statuses == {"3m__vbc_vdn__1": "done", "3m__vbc_vdn__2": "done", "3m__vdn__1": "resume",
                        "3m__vdn__2": "done"}
    run_experiments.run_grid(runner())
    (resumed,) = calls()
    assert "--resume" in resumed["argv"]
    (run,) = [r for r in find_runs(runner().run_dir) if r.key == ("3m", "vdn", 1)]
    assert run.tested and run.test == {"env_steps": 300, "episodes": 256}
    assert list(run.metrics["env_steps"]) == [0, 100, 200, 300]


def test_the_local_backend_never_imports_ray(fake, tmp_path):
    # Ray is for --backend ray alone: a machine without it runs grids as before.
    runner, _ = fake
    script = (f"import sys; from eval import run_experiments as r; r.run_grid(r.RunnerArgs(envs=('3m',), seeds=1, "
              f"run_dir={str(tmp_path / 'runs')!r}, dry_run=True)); print('ray' in sys.modules)")
    environment = {**os.environ, "PYTHONPATH": os.path.dirname(os.path.dirname(run_experiments.__file__))}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=environment, check=True)
    assert out.stdout.splitlines()[-1] == "False"
