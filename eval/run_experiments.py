"""Run a grid of vbc.py trainings (scenarios x methods x seeds), several at once on the local cores.

    python eval/run_experiments.py --envs 3s_vs_4z 2s3z --methods vbc_vdn vbc_qmix fc vdn qmix schednet \\
        --seeds 3 --total-timesteps 2000000
    python eval/run_experiments.py --envs navigation --seeds 3 --total-timesteps 100000 --dry-run   # the plan only

Each run is ``vbc.py`` with the method's flags (``eval/runs.py: METHODS``) and ``--exp-name`` the
method, so it lands in ``<run-dir>/<env>__<method>__<seed>__<time>/``. Running the same command
again skips the runs that reached ``--total-timesteps`` and made their final test, resumes those
that were cut off from their checkpoint.pt (a larger ``--total-timesteps`` extends finished ones
the same way) and starts the rest. Each run's output goes to ``<run-dir>/logs/<env>__<method>__<seed>.log``.

Runs get ``--threads-per-run`` threads each (torch, OpenMP and numba): on a small machine one
thread per run and one run per core is fastest, because torch's spinning threads slow each
other down badly when several multi-threaded processes share the cores.

``--backend ray`` runs them on a Ray cluster instead (``eval/ray_backend.py``), with the same run
folders and the same skip/resume rules; Ray is imported only then.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import tyro
from tqdm import tqdm

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import envs  # noqa: E402
import vbc  # noqa: E402
from eval.child_process import child_environment  # noqa: E402
from eval.runs import METHODS, Run, env_key, find_runs, scenario_of  # noqa: E402


@dataclass
class RunnerArgs:
    """Train every (env, method, seed) of a grid with vbc.py, skipping finished runs, resuming cut ones."""

    envs: tuple[str, ...] = ("3s_vs_4z",)
    """envs to train on (anything vbc.py --env accepts)"""
    methods: tuple[str, ...] = tuple(METHODS)
    """methods: vbc_vdn vbc_qmix fc vdn qmix schednet"""
    seeds: int = 3
    """seeds per (env, method): first-seed, first-seed + 1, ..."""
    first_seed: int = 1
    """the first seed"""
    total_timesteps: int = vbc.DEFAULT_TOTAL_TIMESTEPS
    """environment steps per run"""
    run_dir: str = "runs"
    """where the run folders are (and are looked for)"""
    jobs: int | None = None
    """runs at once (default: one per core with --backend local; as many as the Ray cluster's CPUs hold with ray)"""
    threads_per_run: int = 1
    """torch/OpenMP/numba threads of each run"""
    vbc_args: str = ""
    """more vbc.py flags for every new run, written with '=': --vbc-args="--eval-episodes 16" (a resumed run keeps
    its own)"""
    command: str = ""
    """the training command (default: this Python running vbc.py); tests put a fake here"""
    dry_run: bool = False
    """print the plan and stop: each run, then per env the env steps to go and the hours they take at the
    speed its runs here (and under --speed-from) measured"""
    speed_from: tuple[str, ...] = ()
    """more folders of runs whose measured env steps/s the dry run's hours use (default: --run-dir's only)"""
    poll_seconds: float = 5.0
    """how often the progress bar looks at the runs' metrics"""
    backend: Literal["local", "ray"] = "local"
    """local: processes on this machine; ray: on the nodes of a Ray cluster (eval/ray_backend.py)"""
    address: str | None = None
    """ray: the cluster, 'auto' (the one `ray start` runs on this machine) or ray://HOST:10001 (Ray Client);
    unset, Ray starts on this machine alone"""
    sync_files: bool = False
    """ray: the nodes do not share --run-dir; each run works in --scratch-dir on its node and sends its files to
    --run-dir on the machine running this command after every checkpoint (the head node with ray://)"""
    scratch_dir: str | None = None
    """ray --sync-files: the folder on each node where runs work (default: the node's temporary folder)"""
    resume_without_replay: bool = False
    """resume cut runs whose replay files are gone (their folders copied without replay/) with an empty replay
    buffer (vbc.py --resume-without-replay); without it such a run stops with an error"""
    max_retries: int = 3
    """ray: how often a run whose worker or vbc.py process was killed is restarted from its last checkpoint"""


@dataclass
class Job:
    env: str
    method: str
    seed: int
    status: str  # "done", "resume" or "new"
    argv: list[str]
    run_env: str  # the env as its runs name it (eval.runs.env_key): e.g. '2s3z[auto_acquire=false]'
    new_flags: list[str] = field(default_factory=list)  # vbc.py's flags of this run from scratch (with --run-dir)

    @property
    def key(self) -> tuple[str, str, int]:
        return self.run_env, self.method, self.seed

    @property
    def name(self) -> str:
        return f"{self.env}__{self.method}__{self.seed}"


def validate(args: RunnerArgs) -> None:
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; known methods: {', '.join(METHODS)}")
    for env in args.envs:
        envs.canonical_name(env)  # raises with the known names
    for name in ("seeds", "total_timesteps", "jobs", "threads_per_run"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not args.envs or not args.methods:
        raise ValueError("the grid is empty: give at least one --envs and one --methods")
    if args.max_retries < 0:
        raise ValueError(f"--max-retries must be >= 0, got {args.max_retries}")
    if args.backend == "local":
        given = [flag for flag, value in (("--address", args.address), ("--sync-files", args.sync_files),
                                          ("--scratch-dir", args.scratch_dir)) if value]
        if given:
            raise ValueError(f"{', '.join(given)}: for --backend ray only")
    if args.scratch_dir and not args.sync_files:
        raise ValueError("--scratch-dir is where --sync-files runs work: give --sync-files too")


def given_env_kwargs(vbc_args: str) -> str | None:
    """The --env-kwargs in --vbc-args, if any: runs with other env options are other runs."""
    flags = shlex.split(vbc_args)
    for i, flag in enumerate(flags):
        if flag.startswith("--env-kwargs="):
            return flag.split("=", 1)[1]
        if flag == "--env-kwargs" and i + 1 < len(flags):
            return flags[i + 1]
    return None


def status_of(run: Run | None, total_timesteps: int) -> str:
    """What a grid point needs, given its most advanced run folder (None: there is none): "done",
    "resume" (from its checkpoint.pt: cut, or finished with a smaller budget) or "new"."""
    # A run killed during its final test resumes for the test alone.
    if run is not None and run.env_steps >= total_timesteps and (run.tested or not run.file("checkpoint.pt")):
        return "done"
    return "resume" if run is not None and run.file("checkpoint.pt") else "new"


def resume_argv(base: list[str], checkpoint: str, total_timesteps: int, without_replay: bool) -> list[str]:
    """The command that goes on with a cut run from its checkpoint, to the grid's budget."""
    return base + ["--resume", checkpoint, "--total-timesteps", str(total_timesteps)] + \
        (["--resume-without-replay"] if without_replay else [])


def plan(args: RunnerArgs, base: list[str] | None = None) -> list[Job]:
    """What each run of the grid needs, judged from the run folders already in --run-dir; ``base``
    is the training command (default: --command, else this Python running vbc.py)."""
    validate(args)
    if base is None:
        base = shlex.split(args.command) if args.command else [sys.executable, os.path.join(REPO, "vbc.py")]
    existing = {run.key: run for run in find_runs(args.run_dir)}
    env_kwargs = given_env_kwargs(args.vbc_args)
    jobs = []
    for env in args.envs:
        canonical = envs.canonical_name(env)
        run_env = env_key(canonical, env_kwargs)
        # Seed by seed: a grid stopped part-way leaves every method with as many seeds as the others.
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            for method in args.methods:
                run = existing.get((run_env, method, seed))
                total = ["--total-timesteps", str(args.total_timesteps)]
                new_flags = ["--env", env, "--exp-name", method, "--seed", str(seed), "--run-dir", args.run_dir,
                             *METHODS[method], *total, *shlex.split(args.vbc_args)]
                status = status_of(run, args.total_timesteps)
                if status == "done":
                    argv = []
                elif status == "resume":
                    argv = resume_argv(base, run.file("checkpoint.pt"), args.total_timesteps,
                                       args.resume_without_replay)
                else:
                    argv = base + new_flags
                jobs.append(Job(canonical, method, seed, status, argv, run_env, new_flags))
    return jobs


def steps_reached(args: RunnerArgs, jobs: list[Job]) -> int:
    wanted = {j.key for j in jobs}
    return sum(min(run.env_steps, args.total_timesteps) for run in find_runs(args.run_dir) if run.key in wanted)


def summary(jobs: list[Job], at_once: str, threads: int) -> str:
    return (f"{len(jobs)} runs: {sum(j.status == 'done' for j in jobs)} already finished, "
            f"{sum(j.status == 'resume' for j in jobs)} to resume, {sum(j.status == 'new' for j in jobs)} to start"
            f" ({at_once}, {threads} thread(s) each)")


def last_speeds(runs: list[Run]) -> list[float]:
    """The env steps/s each of ``runs`` reported at its last evaluation, where it reported one."""
    return [r.metrics["steps_per_second"][-1] for r in runs
            if len(r.metrics.get("steps_per_second", [])) and r.metrics["steps_per_second"][-1] > 0]


def print_plan(jobs: list[Job], args: RunnerArgs) -> None:
    """Each run, then per env: the runs to go, their env steps and the hours they take, each run at the
    median env steps/s that the env's runs found here reported at their last evaluation (as they ran:
    with the others side by side)."""
    for j in jobs:
        print(f"  {j.status:<6} {j.name}" + (f"  $ {shlex.join(j.argv)}" if j.argv else ""))
    existing = {run.key: run for run in find_runs(args.run_dir)}
    measured = find_runs([args.run_dir, *args.speed_from])
    at_once = args.jobs or os.cpu_count() or 1
    print(f"plan ({at_once} runs at once):")
    for env in dict.fromkeys(j.run_env for j in jobs):
        todo = [j for j in jobs if j.run_env == env and j.status != "done"]
        steps = sum(args.total_timesteps - min(existing[j.key].env_steps, args.total_timesteps)
                    if j.key in existing else args.total_timesteps for j in todo)
        speeds, of = last_speeds([r for r in measured if r.env == env]), "runs"
        if not speeds:  # the same scenario's runs under other options (unit figures, say): about the same cost
            speeds = last_speeds([r for r in measured if scenario_of(r.env) == scenario_of(env)])
            of = f"runs of {scenario_of(env)} under other options"
        if not speeds:
            print(f"  {env}: {len(todo)} runs, {steps:,} env steps; no run of it measured a speed here "
                  "(--speed-from names folders that have some)")
            continue
        speed = float(np.median(speeds))
        run_hours = steps / speed / 3600
        print(f"  {env}: {len(todo)} runs, {steps:,} env steps, at {speed:,.0f} env steps/s a run (median of "
              f"{len(speeds)} {of}): {run_hours:.1f} run-hours, {run_hours / min(at_once, max(len(todo), 1)):.1f} h "
              f"of wall time")


def run_grid(args: RunnerArgs) -> dict[str, list[str]]:
    """Run the plan; returns the names of the runs by outcome ("skipped", "finished", "failed")."""
    if args.backend == "ray":
        validate(args)  # here, before connecting to a cluster
        from eval import ray_backend

        return ray_backend.run_grid(args, STOP)
    jobs = plan(args)
    todo = [j for j in jobs if j.status != "done"]
    outcome: dict[str, list[str]] = {"skipped": [j.name for j in jobs if j.status == "done"], "finished": [],
                                     "failed": []}
    at_once = args.jobs or os.cpu_count() or 1
    print(summary(jobs, f"{at_once} at once", args.threads_per_run))
    if args.dry_run:
        print_plan(jobs, args)
        return outcome
    if not todo:
        return outcome
    log_dir = os.path.join(args.run_dir, "logs")
    os.makedirs(log_dir, exist_ok=True)
    environment = child_environment(args.threads_per_run)
    waiting, running = list(todo), {}
    # Runs report progress in bursts (one metrics row per evaluation), so the rate is the average
    # since the start (smoothing=0), not tqdm's moving average of bursts, which reads 10x too high.
    bar = tqdm(total=args.total_timesteps * len(jobs), initial=steps_reached(args, jobs), unit="step",
               dynamic_ncols=True, desc="grid", smoothing=0)
    interrupted = False
    try:
        while (waiting or running) and not STOP.requested:
            while waiting and len(running) < at_once:
                job = waiting.pop(0)
                log = open(os.path.join(log_dir, job.name + ".log"), "a")
                log.write(f"$ {shlex.join(job.argv)}\n")
                log.flush()
                running[job.name] = (subprocess.Popen(job.argv, stdout=log, stderr=subprocess.STDOUT,
                                                           env=environment), log)
            STOP.sleep(args.poll_seconds if running else 0)
            for name, (process, log) in list(running.items()):
                if process.poll() is None:
                    continue
                log.close()
                del running[name]
                if process.returncode == 0:
                    outcome["finished"].append(name)
                else:
                    outcome["failed"].append(name)
                    bar.write(f"{name} failed (exit {process.returncode}); see {log.name}")
            bar.set_postfix(running=len(running), done=len(outcome["finished"]) + len(outcome["skipped"]),
                            failed=len(outcome["failed"]), refresh=False)
            # Never backwards: a resumed run first drops the evaluations its checkpoint did not keep.
            bar.update(max(0, steps_reached(args, jobs) - bar.n))
    except KeyboardInterrupt:  # Ctrl-C where main()'s handlers are not installed (run_grid as a library)
        interrupted = True
    if interrupted or STOP.requested:
        for process, _ in running.values():
            process.terminate()
        for process, log in running.values():
            process.wait()
            log.close()
        bar.close()
        STOP.requested = False  # handled: a later run_grid in this process (a library caller) runs
        raise SystemExit("interrupted: the runs keep their checkpoints; the same command resumes them")
    bar.close()
    return outcome


class StopRequest:
    """Set by SIGINT or SIGTERM; the grid loop sees it at its next check and stops the runs.

    The handler only notes the signal: an exception raised from it can land anywhere, e.g. inside
    Popen.poll() with its wait lock taken, and then the cleanup's wait() hangs for ever. A second
    signal (Ctrl-C twice, or `timeout` passing its own on) changes nothing, so the wait for the
    stopping runs is never cut short."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: object) -> None:
        self.requested = True

    def sleep(self, seconds: float) -> None:
        """Sleep up to ``seconds``, waking within 0.1 s of a stop request."""
        deadline = time.monotonic() + seconds
        while not self.requested and (left := deadline - time.monotonic()) > 0:
            time.sleep(min(left, 0.1))


STOP = StopRequest()


def main() -> None:
    # Ctrl-C and `kill` both stop the runs cleanly (their checkpoints stay); a shell's background
    # job would otherwise ignore SIGINT, and SIGTERM would leave the runs going without the runner.
    signal.signal(signal.SIGINT, STOP)
    signal.signal(signal.SIGTERM, STOP)
    args = tyro.cli(RunnerArgs)
    try:
        outcome = run_grid(args)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None
    if args.dry_run:
        return
    print(f"finished {len(outcome['finished'])}, skipped {len(outcome['skipped'])} (already done), "
          f"failed {len(outcome['failed'])}" + (f": {', '.join(outcome['failed'])}" if outcome["failed"] else ""))
    if outcome["failed"]:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
