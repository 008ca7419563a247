"""The experiment runner's Ray backend: every (env, method, seed) of a grid runs on a Ray cluster.

``python eval/run_experiments.py ... --backend ray [--address auto | ray://HOST:10001] [--sync-files]``

Each run is one Ray actor holding ``--threads-per-run`` CPUs (and a GPU with ``--vbc-args=--cuda``)
on whichever node Ray gives it, running vbc.py as a child process. An actor, not a task: a task
blocked in ray.get lends its CPUs to the next queued task, and the runs' calls to the store would
then put more vbc.py processes on a node than it has cores.

What a run needs (skip, resume, start) is judged by the local backend's rules
(``run_experiments.status_of``) by a small actor, the run store, pinned to the node of the driver:
it reads and writes ``--run-dir`` there, so under Ray Client (ray://) --run-dir is a path on the
head node.

Files. By default every node sees ``--run-dir`` at the same path (a shared filesystem) and vbc.py
writes its run folder there directly. With ``--sync-files`` a run works in a scratch folder on its
node: it first fetches the run folder from the store (to resume), and after every new checkpoint
and at its end sends the changed files back, the store writing them atomically in an order that
keeps --run-dir resumable at every moment (metrics, then replay files, then checkpoint.pt).

Faults. A run whose worker dies (its node lost, the process killed), or whose vbc.py is killed
by a signal, is restarted up to ``--max-retries`` times, on any node; the restart resumes from
the last checkpoint in --run-dir. vbc.py exiting with an error is reported as failed, with its
log's last lines, and not retried. Ctrl-C cancels the runs, which stop their vbc.py with SIGINT
(a checkpoint is written atomically, so the last one stays whole) and, with --sync-files, send
their files a last time.

This module is imported only with ``--backend ray``; the runs' side of it imports neither torch
nor the rest of the project, so a run's worker stays small next to its vbc.py.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from typing import Any

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from eval.child_process import child_environment

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Shipped to every node as the working_dir of the runs, so they run this very code: the run folders,
# results and caches stay behind (Ray leaves .git out by itself).
CODE_EXCLUDES = ["/results", "/runs", "/figures", "__pycache__", "*.pyc", ".pytest_cache", ".ruff_cache"]

POLL_SECONDS = 0.5  # how often a run's worker looks at its vbc.py (exit, new checkpoint, cancel)
STOP_GRACE_SECONDS = 60.0  # how long a cancelled run may take to stop before its worker is killed
LOG_TAIL_LINES = 12


class ChildKilled(Exception):
    """vbc.py was killed by a signal (the OOM killer, a person, a dying node): Ray retries the run."""


class Superseded(Exception):
    """The store refused a sync: a later attempt of this run has begun elsewhere, so this one stops."""


@dataclass
class Spec:
    """What a run's worker needs to run one grid point, none of it from the driver's filesystem."""

    name: str  # env__method__seed, the log's name
    key: tuple[str, str, int]  # (run env, method, seed) as eval.runs names runs
    new_flags: list[str]  # vbc.py's flags for the run from scratch, with a --run-dir to replace
    total_timesteps: int
    threads: int
    command: str  # the training command; empty: this node's Python running vbc.py
    run_dir: str  # absolute, as the store's node sees it
    sync_files: bool
    scratch_dir: str | None
    resume_without_replay: bool  # a cut run whose replay files are gone resumes with an empty buffer


# ----------------------------------------------------------------------------- logs

BAR = re.compile(r"\d+/\d+ \[")  # a tqdm progress bar, which vbc.py redraws in its log with \r


def log_lines(text: str) -> list[str]:
    """A log's lines as a person reads them: progress bars dropped, \\r-redrawn pieces split."""
    return [line.strip() for line in re.split(r"[\r\n]+", text) if line.strip() and not BAR.search(line)]


def read_text(path: str) -> str:
    try:
        with open(path, errors="replace") as f:
            return f.read()
    except FileNotFoundError:
        return ""


def last_evaluation(text: str) -> str:
    """The last evaluation line of a vbc.py log and its final test's line, if any."""
    lines = log_lines(text)
    steps = [line for line in lines if line.startswith("step ")]
    tests = [line for line in lines if line.startswith("final test: win")]
    return "  |  ".join(steps[-1:] + tests[-1:]) or "(no evaluation)"


def tail(text: str, lines: int = LOG_TAIL_LINES) -> str:
    return "\n".join(log_lines(text)[-lines:])


# ----------------------------------------------------------------------------- files

def write_atomically(path: str, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".sync.tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def safe_join(root: str, *parts: str) -> str:
    """``root/parts`` refusing anything that would leave ``root`` (a run folder's files come from the nodes)."""
    path = os.path.normpath(os.path.join(root, *parts))
    if os.path.commonpath([path, os.path.normpath(root)]) != os.path.normpath(root) or path == os.path.normpath(root):
        raise ValueError(f"{os.path.join(*parts)!r} is not a file inside {root!r}")
    return path


def folder_files(folder: str) -> list[str]:
    """The files of a run folder, relative to it, without temporary ones."""
    found = []
    for top, _, names in os.walk(folder):
        for name in names:
            if not name.endswith(".tmp"):
                found.append(os.path.relpath(os.path.join(top, name), folder))
    return sorted(found)


def file_state(path: str) -> tuple[int, int, int] | None:
    """What tells a file's versions apart: vbc.py replaces checkpoint.pt by renaming a new file."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def sync_order(rel: str) -> int:
    """The store writes metrics and the small files first, replay files next, checkpoint.pt last:
    at every moment --run-dir holds a checkpoint whose replay files and metrics rows are there."""
    return 2 if rel == "checkpoint.pt" else 1 if rel.startswith("replay" + os.sep) else 0


# ----------------------------------------------------------------------------- the run store

@ray.remote(num_cpus=0)
class RunStore:
    """--run-dir on the driver's node: the plan, each attempt's start, the files of --sync-files runs
    and the logs. One call at a time, so a sync is never half-seen by a fetch."""

    def __init__(self, run_dir: str) -> None:
        self.run_dir = run_dir
        self.attempts: dict[str, int] = {}
        self.notes: list[str] = []

    def plan(self, args: Any) -> list:
        from eval import run_experiments

        return run_experiments.plan(args, base=["python", "vbc.py"])

    def begin(self, name: str, key: tuple[str, str, int], total_timesteps: int) -> dict:
        """A new attempt of run ``name``: what it needs now (a retry finds the checkpoint its last
        attempt left), the run folder's files to fetch, and its attempt number, which fences off
        the syncs of any earlier attempt still going on a node that Ray gave up for lost."""
        from eval import run_experiments
        from eval.runs import find_runs

        run = next((r for r in find_runs(self.run_dir) if r.key == tuple(key)), None)
        status = run_experiments.status_of(run, total_timesteps)
        self.attempts[name] = attempt = self.attempts.get(name, 0) + 1
        decision = {"status": status, "attempt": attempt, "folder": None, "files": [], "steps": None}
        if status == "resume":
            decision["folder"] = os.path.basename(run.path)
            decision["files"] = folder_files(run.path)
            decision["steps"] = self.checkpoint_steps(os.path.join(run.path, "checkpoint.pt"))
        return decision

    @staticmethod
    def checkpoint_steps(path: str) -> int | None:
        import vbc

        try:
            return int(vbc.load_checkpoint(path)["progress"]["env_steps"])
        except (ValueError, KeyError):
            return None

    def read(self, folder: str, rel: str) -> bytes:
        with open(safe_join(self.run_dir, folder, rel), "rb") as f:
            return f.read()

    def sync(self, name: str, attempt: int, folder: str | None, files: dict[str, bytes],
             replay_kept: list[str] | None, log: bytes) -> bool:
        """Write a run's changed files (``sync_order``) and the new part of its log; drop the replay
        files its vbc.py dropped. False, writing nothing, for an attempt that was superseded."""
        if self.attempts.get(name) != attempt:
            return False
        if folder is not None:
            root = safe_join(self.run_dir, folder)
            for rel in sorted(files, key=sync_order):
                write_atomically(safe_join(root, rel), files[rel])
            replay = os.path.join(root, "replay")
            if replay_kept is not None and os.path.isdir(replay):
                kept = set(replay_kept)
                for entry in os.listdir(replay):
                    rel = os.path.join("replay", entry)
                    if entry.startswith("episodes_") and not entry.endswith(".tmp") and rel not in kept:
                        os.remove(os.path.join(replay, entry))
        if log:
            self.append_log(name, log)
        return True

    def append_log(self, name: str, data: bytes) -> None:
        path = safe_join(self.run_dir, "logs", name + ".log")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "ab") as f:
            f.write(data)

    def log_tail(self, name: str) -> str:
        return tail(read_text(os.path.join(self.run_dir, "logs", name + ".log")))

    def note(self, text: str) -> None:
        self.notes.append(text)

    def take_notes(self) -> list[str]:
        notes, self.notes = self.notes, []
        return notes


# ----------------------------------------------------------------------------- a run

# Starts vbc.py (exec, so it keeps the launcher's pid) with SIGINT unblocked, which a Ray worker
# blocks and a child inherits blocked, so that ray.cancel can stop it as Ctrl-C does; and, on Linux,
# so that it dies with the run's worker (PR_SET_PDEATHSIG, kept across exec): a killed worker must
# leave no vbc.py writing beside its retry. A launcher rather than Popen's preexec_fn, which may
# deadlock in a process with threads, as a Ray worker is.
LAUNCHER = """
import ctypes, os, signal, sys
signal.pthread_sigmask(signal.SIG_SETMASK, [])
if sys.platform.startswith("linux"):
    ctypes.CDLL(None).prctl(1, signal.SIGKILL)
    if os.getppid() != int(sys.argv[1]):  # the worker died before prctl took
        os._exit(1)
os.execvp(sys.argv[2], sys.argv[2:])
"""


def launched(argv: list[str]) -> list[str]:
    return [sys.executable, "-c", LAUNCHER, str(os.getpid()), *argv]


def with_run_dir(flags: list[str], run_dir: str) -> list[str]:
    i = flags.index("--run-dir")
    return flags[:i + 1] + [run_dir] + flags[i + 2:]


@dataclass
class Syncer:
    """Sends a --sync-files run's changed files to the store: after each new checkpoint.pt and at the end."""

    store: Any
    name: str
    attempt: int
    work: str  # the scratch --run-dir of this attempt: it holds this run's folder only
    log_path: str
    sent: dict[str, tuple[int, int, int]] = field(default_factory=dict)  # file -> its state when last sent
    log_sent: int = 0

    def folder(self) -> str | None:
        names = [n for n in os.listdir(self.work) if os.path.isdir(os.path.join(self.work, n))]
        return names[0] if names else None

    def due(self) -> bool:
        folder = self.folder()
        if folder is None:
            return False
        state = file_state(os.path.join(self.work, folder, "checkpoint.pt"))
        return state is not None and state != self.sent.get("checkpoint.pt")

    def snapshot(self, root: str) -> tuple[dict[str, bytes], dict[str, tuple], list[str]]:
        """The changed files of a consistent moment: checkpoint.pt first, then the rest; retried if
        vbc.py replaced the checkpoint meanwhile (its replay files may then be pruned)."""
        checkpoint = os.path.join(root, "checkpoint.pt")
        for _ in range(20):
            files, states, complete = {}, {}, True
            before = file_state(checkpoint)
            if before is not None and before != self.sent.get("checkpoint.pt"):
                try:
                    with open(checkpoint, "rb") as f:
                        files["checkpoint.pt"] = f.read()
                    states["checkpoint.pt"] = before
                except FileNotFoundError:
                    complete = False
            listing = [rel for rel in folder_files(root) if rel != "checkpoint.pt"]
            for rel in listing:
                state = file_state(os.path.join(root, rel))
                if state is None:
                    complete = False
                    continue
                if state == self.sent.get(rel):
                    continue
                try:
                    with open(os.path.join(root, rel), "rb") as f:
                        data = f.read()
                except FileNotFoundError:
                    complete = False
                    continue
                if rel == "metrics.csv":  # a row being appended goes next time
                    data = data[:data.rfind(b"\n") + 1]
                files[rel], states[rel] = data, state
            if complete and file_state(checkpoint) == before:
                return files, states, [rel for rel in listing if rel.startswith("replay" + os.sep)]
            time.sleep(0.05)
        raise RuntimeError(f"{root}: checkpoint.pt kept changing while its files were read")

    def sync(self) -> None:
        folder = self.folder()
        files, states, replay = ({}, {}, None) if folder is None else self.snapshot(os.path.join(self.work, folder))
        with open(self.log_path, "rb") as f:
            f.seek(self.log_sent)
            log = f.read()
        if not ray.get(self.store.sync.remote(self.name, self.attempt, folder, files, replay, log)):
            raise Superseded(f"{self.name}: attempt {self.attempt} was superseded by a later one")
        self.sent.update(states)
        self.log_sent += len(log)


def fetch(store: Any, folder: str, files: list[str], target: str) -> dict[str, tuple[int, int, int]]:
    """The run folder from the store into ``target``/``folder``, file by file; the files' states."""
    states = {}
    for rel in files:
        path = safe_join(target, folder, rel)
        write_atomically(path, ray.get(store.read.remote(folder, rel)))
        states[rel] = file_state(path)
    return states


def stop(process: subprocess.Popen) -> None:
    """SIGINT, as Ctrl-C: vbc.py stops with its last checkpoint whole; SIGKILL if it will not."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=STOP_GRACE_SECONDS / 2)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run_attempt(spec: Spec, store: Any) -> dict:
    """One attempt of one run: resume or start it, watch it, sync it; the outcome, or ChildKilled."""
    decision = ray.get(store.begin.remote(spec.name, spec.key, spec.total_timesteps))
    attempt = decision["attempt"]
    if decision["status"] == "done":  # a retry of an attempt that finished before its worker died
        return {"name": spec.name, "status": "finished", "returncode": 0, "line": "(already finished)"}
    if spec.sync_files:
        scratch = spec.scratch_dir or os.path.join(tempfile.gettempdir(), "vbc_ray_runs")
        work = os.path.join(scratch, spec.name)
        shutil.rmtree(work, ignore_errors=True)  # an earlier attempt's copy on this node: --run-dir is newer
        os.makedirs(work)
        log_path = os.path.join(scratch, spec.name + ".log")
        log = open(log_path, "w")
    else:
        work = spec.run_dir
        log_path = os.path.join(spec.run_dir, "logs", spec.name + ".log")
        os.makedirs(os.path.dirname(log_path), exist_ok=True)
        log = open(log_path, "a")
    syncer = Syncer(store, spec.name, attempt, work, log_path) if spec.sync_files else None
    base = shlex.split(spec.command) if spec.command else [sys.executable, os.path.join(REPO, "vbc.py")]
    if decision["status"] == "resume":
        from eval.run_experiments import resume_argv

        if syncer is not None:
            syncer.sent = fetch(store, decision["folder"], decision["files"], work)
        checkpoint = os.path.join(work, decision["folder"], "checkpoint.pt")
        argv = resume_argv(base, checkpoint, spec.total_timesteps, spec.resume_without_replay)
        what = f"resume from the checkpoint at step {decision['steps']}"
    else:
        argv = base + with_run_dir(spec.new_flags, work)
        what = "start"
    node = socket.gethostname()
    log.write(f"# attempt {attempt} on {node} (worker pid {os.getpid()}): {what}\n$ {shlex.join(argv)}\n")
    log.flush()
    store.note.remote(f"{spec.name}: attempt {attempt} on {node}, {what}")
    process = subprocess.Popen(launched(argv), stdout=log, stderr=subprocess.STDOUT,
                               env=child_environment(spec.threads))
    cancelled = False
    try:
        while process.poll() is None:
            time.sleep(POLL_SECONDS)
            if ray.get_runtime_context().is_canceled():  # ray.cancel: stop vbc.py, its checkpoint kept
                cancelled = True
                stop(process)
            elif syncer is not None and syncer.due():
                syncer.sync()
    except Superseded:
        process.kill()
        process.wait()
        log.close()
        raise
    log.close()
    text = read_text(log_path)
    if syncer is not None:
        syncer.sync()
        shutil.rmtree(work, ignore_errors=True)  # all of it is in --run-dir now
        os.remove(log_path)
    if cancelled:
        return {"name": spec.name, "status": "cancelled", "returncode": process.returncode, "line": "", "tail": ""}
    if process.returncode < 0:
        raise ChildKilled(f"{spec.name}: vbc.py was killed by signal {-process.returncode}\n{tail(text)}")
    outcome = "finished" if process.returncode == 0 else "failed"
    return {"name": spec.name, "status": outcome, "returncode": process.returncode, "line": last_evaluation(text),
            "tail": tail(text) if outcome == "failed" else ""}


@ray.remote
class RunWorker:
    """One run's worker: holds the run's CPUs (and GPU) while it lives; Ray restarts it after a crash."""

    def run(self, spec: Spec, store: Any) -> dict:
        return run_attempt(spec, store)


# ----------------------------------------------------------------------------- the driver

def code_env(*folders: str | None) -> dict:
    """The runtime_env shipping this checkout to every node as the working_dir of the runs, without
    the ``folders`` (--run-dir, --scratch-dir) where they lie inside it. Ray takes a local folder only
    for a whole job (ray.init), so a caller who connects first passes this to ray.init."""
    excludes = list(CODE_EXCLUDES)
    for folder in folders:
        if folder and os.path.abspath(folder).startswith(REPO + os.sep):
            excludes.append("/" + os.path.relpath(os.path.abspath(folder), REPO))
    return {"working_dir": REPO, "excludes": excludes}


def connect(args: Any) -> bool:
    """ray.init unless already connected (a caller's own cluster, as in the tests); whether we did.
    The signal handlers are kept: ray.init replaces SIGTERM's with one that exits at once."""
    if ray.is_initialized():
        return False
    handlers = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    ray.init(address=args.address, runtime_env=code_env(args.run_dir, args.scratch_dir))
    signal.signal(signal.SIGINT, handlers[0])
    signal.signal(signal.SIGTERM, handlers[1])
    return True


def run_grid(args: Any, stop_request: Any) -> dict[str, list[str]]:
    """run_experiments.run_grid on Ray (args: a RunnerArgs, validated); ``stop_request``: its StopRequest."""
    from eval.run_experiments import print_plan, summary

    args = replace(args, run_dir=os.path.abspath(args.run_dir),
                   scratch_dir=os.path.abspath(args.scratch_dir) if args.scratch_dir else None)
    started = connect(args)
    try:
        here = ray.get_runtime_context().get_node_id()
        store = RunStore.options(scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote(
            args.run_dir)
        jobs = ray.get(store.plan.remote(args))
        where = "shared --run-dir" if not args.sync_files else "files synced to --run-dir"
        print(summary(jobs, f"Ray: {args.jobs or 'as many as the cluster holds'} at once, {where}",
                      args.threads_per_run))
        outcome: dict[str, list[str]] = {"skipped": [j.name for j in jobs if j.status == "done"], "finished": [],
                                         "failed": []}
        if args.dry_run:
            print_plan(jobs, args)
            return outcome
        todo = [j for j in jobs if j.status != "done"]
        if todo:
            warn_if_no_node_fits(worker_options(args))
            run_all(args, todo, len(jobs), store, outcome, stop_request)
        return outcome
    finally:
        if started:
            ray.shutdown()


def worker_options(args: Any) -> dict:
    gpus = 1 if "--cuda" in shlex.split(args.vbc_args) else 0
    return {"num_cpus": args.threads_per_run, "num_gpus": gpus, "max_restarts": args.max_retries,
            "max_task_retries": args.max_retries}


def warn_if_no_node_fits(options: dict) -> None:
    """Runs that no node can hold wait for one that can (an autoscaler may add it): say so, not hang mute."""
    need = {"CPU": options["num_cpus"], "GPU": options["num_gpus"]}
    fits = [n for n in ray.nodes() if n["Alive"] and all(n["Resources"].get(k, 0) >= v for k, v in need.items() if v)]
    if not fits:
        wanted = f"{need['CPU']} CPU(s)" + (" and a GPU" if need["GPU"] else "")
        print(f"warning: no node of the cluster has {wanted} now; the runs wait until one joins")


def run_all(args: Any, todo: list, total: int, store: Any, outcome: dict[str, list[str]], stop_request: Any) -> None:
    """Start a worker per run (all at once: Ray queues those the cluster cannot hold yet, or at most
    --jobs), report each as it ends, free its CPUs; on a stop request, cancel them all."""
    from tqdm import tqdm

    waiting = [Spec(j.name, j.key, j.new_flags, args.total_timesteps, args.threads_per_run, args.command,
                    args.run_dir, args.sync_files, args.scratch_dir, args.resume_without_replay) for j in todo]
    running: dict[Any, tuple[str, Any]] = {}  # the run call -> (run name, its worker)
    bar = tqdm(total=total, initial=total - len(todo), unit="run", dynamic_ncols=True, desc="grid", smoothing=0)
    last_notes = 0.0
    try:
        while (waiting or running) and not stop_request.requested:
            while waiting and (args.jobs is None or len(running) < args.jobs):
                spec = waiting.pop(0)
                worker = RunWorker.options(**worker_options(args)).remote()
                running[worker.run.options(retry_exceptions=[ChildKilled]).remote(spec, store)] = spec.name, worker
            ready, _ = ray.wait(list(running), num_returns=1, timeout=0.2)
            if time.monotonic() - last_notes >= args.poll_seconds or ready:
                for note in ray.get(store.take_notes.remote()):
                    bar.write(note)
                last_notes = time.monotonic()
            for ref in ready:
                name, worker = running.pop(ref)
                report(name, ref, store, outcome, bar)
                ray.kill(worker)
                bar.update(1)
            bar.set_postfix(failed=len(outcome["failed"]), refresh=False)
    except KeyboardInterrupt:  # Ctrl-C where run_experiments.main()'s handlers are not installed
        stop_request.requested = True
    if stop_request.requested:
        bar.write(f"stopping {len(running)} run(s) ...")
        cancel(running)
        bar.close()
        stop_request.requested = False  # handled: a later run_grid in this process runs
        raise SystemExit("interrupted: the runs keep their checkpoints; the same command resumes them")
    bar.close()


def report(name: str, ref: Any, store: Any, outcome: dict[str, list[str]], bar: Any) -> None:
    """A finished run's outcome into ``outcome``, with its last evaluation, or why it failed."""
    try:
        result = ray.get(ref)
    except (ray.exceptions.RayError, ChildKilled) as error:  # retries spent: the worker or vbc.py kept dying
        outcome["failed"].append(name)
        cause = getattr(error, "cause", None) or error  # a RayTaskError wraps the run's own exception
        why = (str(cause).strip().splitlines() or [""])[0]
        bar.write(f"{name} failed after its retries ({type(cause).__name__}: {why}); its log ends:\n"
                  f"{ray.get(store.log_tail.remote(name))}")
        return
    if result["status"] == "finished":
        outcome["finished"].append(name)
        bar.write(f"{name} finished: {result['line']}")
    else:
        outcome["failed"].append(name)
        bar.write(f"{name} failed (exit {result['returncode']}); its log ends:\n{result['tail']}")


def cancel(running: dict[Any, tuple[str, Any]]) -> None:
    """Cancel the runs: each stops its vbc.py (SIGINT) and syncs; then their workers go. One that takes
    longer than STOP_GRACE_SECONDS loses its worker at once (vbc.py dies with it; its last checkpoint is
    whole). Workers still queued are never started."""
    refs = list(running)
    for ref in refs:
        ray.cancel(ref)
    if refs:
        ray.wait(refs, num_returns=len(refs), timeout=STOP_GRACE_SECONDS)
    for _, worker in running.values():
        ray.kill(worker)
