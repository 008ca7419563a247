"""Training throughput of vbc.py: micro figures, a profile of a real run, a comparison with an older commit.

    python eval/benchmark_train.py                        # micro: acting and gradient steps (3s_vs_4z)
    python eval/benchmark_train.py --profile --markdown   # where a default training run spends its time
    python eval/benchmark_train.py --baseline b6a152f     # both trees (micro twice, alternating), end to end

Micro: env steps/s of collecting (8 envs, full communication, epsilon 0.1; network, env step and
building episodes, as training does) and ms per gradient step at batch 32 (sampling included) for
VDN, QMIX and VBC+VDN on 200 episodes of random play, then the same as one ``RESULT {json}`` line.
Figures only: nothing here asserts a timing.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import importlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from types import ModuleType

import numpy as np
import torch

HERE = os.path.abspath(__file__)
ROOT = os.path.dirname(os.path.dirname(HERE))
vbc: ModuleType  # imported by main() from --tree: this repository or a baseline's worktree
envs: ModuleType


def per_second(fn: Callable[[], object], seconds: float, warmup: int = 3) -> float:
    """Calls of ``fn`` per second over about ``seconds`` (3 calls at least), after ``warmup`` untimed ones."""
    for _ in range(warmup):  # numba compiles the env's kernels; caches and allocators warm up
        fn()
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or calls < 3:
        fn()
        calls += 1
    return calls / elapsed


def print_table(rows: list[tuple[str, ...]], markdown: bool) -> None:
    """rows[0] is the header; the first column left-aligned, the others right-aligned, or a Markdown table."""
    if markdown:
        lines = [rows[0], ("---",) + ("---:",) * (len(rows[0]) - 1), *rows[1:]]
        print("\n".join("| " + " | ".join(r) + " |" for r in lines))
        return
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join([r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:], strict=True)]))


def make_learner(args: object, env: object) -> object:
    args = vbc.resolve_args(args, env.n_agents)
    return vbc.Learner(args, env.n_agents, env.obs_dim, env.state_dim, env.n_actions, torch.device("cpu"))


def random_episodes(env: object, count: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``count`` replay-buffer entries from uniform random play (the env autoresets finished battles)."""
    rng = np.random.default_rng(seed)
    obs, state, avail = env.reset(seed=seed)
    steps: list[list[tuple]] = [[] for _ in range(env.num_envs)]
    episodes = []
    while len(episodes) < count:
        actions = (rng.random(avail.shape) * avail).argmax(-1)
        next_obs, next_state, next_avail, reward, done, info = env.step(actions)
        for e in range(env.num_envs):
            steps[e].append((obs[e], state[e], avail[e], actions[e], reward[e]))
        for e in np.flatnonzero(done):
            o, s, av, act, r = zip(*steps[e], strict=True)
            episodes.append({"obs": np.stack([*o, info["final_obs"][e]]).astype(np.float32),
                             "state": np.stack([*s, info["final_state"][e]]).astype(np.float32),
                             "avail": np.stack([*av, info["final_avail"][e]]).astype(bool),
                             "actions": np.stack(act).astype(np.int64), "reward": np.array(r, dtype=np.float32),
                             "terminated": bool(info["terminated"][e])})
            steps[e] = []
        obs, state, avail = next_obs, next_state, next_avail
    return episodes[:count]


def acting_step(env: object, learner: object, epsilon: float, rng: np.random.Generator) -> Callable[[], object]:
    """One collecting step of all envs as the tree's training loop takes it: collect_step, or b6a152f's loop."""
    args, E, N = learner.args, env.num_envs, env.n_agents
    obs, state, avail = env.reset(seed=0)
    h, last = torch.zeros(E * N, args.hidden_dim), np.zeros((E, N), dtype=np.int64)
    if hasattr(vbc, "collect_step"):
        acting = vbc.ActingState(obs, state, avail, h=h, last_actions=last,
                                 recorder=vbc.EpisodeRecorder(E, env.episode_limit))
        return lambda: vbc.collect_step(learner, env, acting, epsilon, rng)
    steps: list[list[tuple]] = [[] for _ in range(E)]

    def old_step() -> None:  # the old train()'s collection, without adding to the buffer
        nonlocal obs, state, avail, h, last
        local_q, messages, importance, h, alive = learner.act_step(obs, avail, last, h)
        q = vbc.global_q(args, local_q, messages, importance, alive, vbc.training_pairs(args, alive, importance))
        actions = vbc.epsilon_greedy(q, avail, epsilon, rng)
        next_obs, next_state, next_avail, reward, done, info = env.step(actions)
        for e in range(E):
            steps[e].append((obs[e], state[e], avail[e], actions[e], reward[e]))
        for e in np.flatnonzero(done):
            vbc.finished_episode(steps[e], info, e)
            steps[e] = []
        obs, state, avail = next_obs, next_state, next_avail
        last = np.where(done[:, None], 0, actions)
        h = vbc.forget_finished(h, done, N)
    return old_step


def filled_buffer(episodes: list[dict[str, np.ndarray]]) -> object:
    """A replay buffer holding exactly ``episodes``."""
    buffer = vbc.EpisodeBuffer(len(episodes))
    for ep in episodes:
        buffer.add(ep)
    return buffer


def gradient_step_ms(env: object, episodes: list[dict[str, np.ndarray]], args: object, seconds: float) -> float:
    """ms per ``learner.train_step(buffer.sample(32, rng))``, a call that old and new vbc.py both take."""
    learner, buffer, rng = make_learner(args, env), filled_buffer(episodes), np.random.default_rng(0)
    return 1000 / per_second(lambda: learner.train_step(buffer.sample(32, rng)), seconds)


def gru_floor_ms(env_name: str, env: object, episodes: list[dict[str, np.ndarray]],
                 seconds: float) -> tuple[float, float]:
    """ms of the GRU's work in one VDN gradient step at batch 32 (online forward and backward, target
    forward), as the step runs it and with every packed row in one step: the same matrix products
    and elementwise work without the per-step loop, a floor for any loop over time on this CPU."""
    learner = make_learner(vbc.Args(env=env_name, comm="none", mixer="vdn"), env)
    batch = learner.batch_to_device(filled_buffer(episodes).sample(32, np.random.default_rng(0)))
    sizes = [size * env.n_agents for size in batch["batch_sizes"]]
    online, target = learner.agent.gru, learner.target_agent.gru
    x = torch.randn(sum(sizes), online.hidden_size, generator=torch.Generator().manual_seed(0), requires_grad=True)

    def gru_work(batch_sizes: list[int]) -> None:
        vbc.gru_sequences(online, x, batch_sizes).sum().backward()
        with torch.no_grad():
            vbc.gru_sequences(target, x, batch_sizes)
    as_run, one_step = (per_second(lambda sizes=s: gru_work(sizes), seconds) for s in (sizes, [sum(sizes)]))
    return 1000 / as_run, 1000 / one_step


def micro(a: argparse.Namespace) -> None:
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, env {a.env}, vbc.py of {a.tree}")
    env = envs.make(a.env, num_envs=8, seed=0)
    episodes = random_episodes(env, 200)
    lengths = np.array([len(ep["actions"]) for ep in episodes])
    print(f"200 episodes of random play: length mean {lengths.mean():.1f}, min {lengths.min()}, max {lengths.max()}")
    torch.manual_seed(0)
    learner = make_learner(vbc.Args(env=a.env, comm="full", lambda_var=0.0), env)
    acting = env.num_envs * per_second(acting_step(env, learner, 0.1, np.random.default_rng(0)), a.seconds, 20)
    print(f"acting: {acting:,.0f} env steps/s (8 envs, full communication, epsilon 0.1)")
    grad_ms = {}
    for name, comm, mixer in (("vdn", "none", "vdn"), ("qmix", "none", "qmix"), ("vbc", "vbc", "vdn")):
        grad_ms[name] = gradient_step_ms(env, episodes, vbc.Args(env=a.env, comm=comm, mixer=mixer), a.seconds)
        print(f"learning ({name}: comm {comm}, mixer {mixer}): {grad_ms[name]:.1f} ms per gradient step, batch 32")
    gru_ms = {}
    if hasattr(vbc, "gru_sequences"):  # (trees before the packed batches lack it)
        gru_ms["as_run"], gru_ms["one_step"] = gru_floor_ms(a.env, env, episodes, a.seconds)
        print(f"the GRU's work in a VDN gradient step: {gru_ms['as_run']:.1f} ms as run, {gru_ms['one_step']:.1f} ms "
              "with every row in one step (its products and elementwise work alone: a floor on this CPU)")
    print("RESULT " + json.dumps({"torch": torch.__version__, "threads": torch.get_num_threads(), "env": a.env,
                                  "acting": acting, "grad_ms": grad_ms, "gru_ms": gru_ms,
                                  "episode_length": {"mean": float(lengths.mean()), "max": int(lengths.max())}}))


class PhaseTimer:
    """Seconds per phase, each moment charged to the innermost active phase (the top of a stack). Inside an
    absorbing phase nothing opens another: evaluation's network calls and env steps count as evaluation, and
    the training pairs computed inside the loss as the loss, not as acting."""

    ABSORBING = ("evaluation", "checkpoint writing", "gradient step: forward (loss)")

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.stack: list[str] = []
        self.since = 0.0

    def _charge_top(self) -> None:
        now = time.perf_counter()
        if self.stack:
            self.seconds[self.stack[-1]] = self.seconds.get(self.stack[-1], 0.0) + now - self.since
        self.since = now

    def wrap(self, phase: str, fn: Callable) -> Callable:
        @functools.wraps(fn)  # (keeps attributes such as torch's `hooked` flag on Optimizer.step)
        def timed(*args, **kwargs):
            if self.stack and self.stack[-1] in self.ABSORBING:
                return fn(*args, **kwargs)
            self._charge_top()
            self.stack.append(phase)
            try:
                return fn(*args, **kwargs)
            finally:
                self._charge_top()
                self.stack.pop()
        return timed


def phase_targets(combat_env: type) -> list[tuple[str, object, tuple[str, ...]]]:
    """(phase, owner, attribute names) to wrap; what the imported vbc lacks is skipped (old trees)."""
    learner, buffer = vbc.Learner, vbc.EpisodeBuffer
    return [("acting (network forward)", learner, ("act_step",)),
            ("acting (network forward)", vbc, ("combined_q", "global_q", "training_pairs", "epsilon_greedy")),
            ("env step", combat_env, ("step",)),
            ("building episodes", getattr(vbc, "EpisodeRecorder", None), ("record", "record_reward", "finish")),
            ("building episodes", vbc, ("finished_episode",)),
            ("storing in the buffer", buffer, ("add",)),
            ("sampling and packing the batch", buffer, ("sample",)),
            ("batch to tensors", learner, ("batch_to_device",)),
            ("gradient step: forward (loss)", vbc, ("compute_loss",)),
            ("gradient step: backward", torch.Tensor, ("backward",)),
            ("gradient step: clip + optimiser", vbc.nn.utils, ("clip_grad_norm_",)),  # where vbc looks it up
            ("gradient step: clip + optimiser", torch.optim.RMSprop, ("step",)),
            ("target updates", learner, ("update_targets",)),
            ("evaluation", vbc, ("evaluate",)),
            ("checkpoint writing", vbc, ("save_checkpoint", "save_model"))]


@contextlib.contextmanager
def patched(timer: PhaseTimer, targets: list[tuple[str, object, tuple[str, ...]]]) -> Iterator[None]:
    """The targets wrapped by ``timer`` inside the block, restored after it (also on an error)."""
    saved = []
    try:
        for phase, owner, names in targets:
            for name in (n for n in names if owner is not None and hasattr(owner, n)):
                saved.append((owner, name, vars(owner).get(name)))  # None: inherited, not the owner's own
                setattr(owner, name, timer.wrap(phase, getattr(owner, name)))
        yield
    finally:
        for owner, name, original in reversed(saved):
            if original is None:
                delattr(owner, name)  # uncovers the inherited attribute
            else:
                setattr(owner, name, original)


def profile(a: argparse.Namespace) -> None:
    from envs.combat.env import CombatEnv

    timer, targets = PhaseTimer(), phase_targets(CombatEnv)
    print(f"profiling vbc.train on {a.env}, {a.profile_steps:,} env steps, {torch.get_num_threads()} threads",
          file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="vbc_profile_") as tmp:
        with patched(timer, targets), contextlib.redirect_stdout(sys.stderr):  # stdout: only the table
            start = time.perf_counter()
            run_dir = vbc.train(vbc.Args(env=a.env, seed=1, total_timesteps=a.profile_steps, run_dir=tmp))
            wall = time.perf_counter() - start
        with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
            env_steps = int(float(list(csv.DictReader(f))[-1]["env_steps"]))
    rows = [(p, timer.seconds.get(p, 0.0)) for p in dict.fromkeys(phase for phase, _, _ in targets)]
    rows += [("other (loop, logging)", wall - sum(timer.seconds.values())), ("total", wall)]
    print_table([("phase", "seconds", "share of wall time", "ms per 1,000 env steps")]
                + [(p, f"{s:.2f}", f"{s / wall:.1%}", f"{1e6 * s / env_steps:.1f}") for p, s in rows], a.markdown)
    print(f"\n{env_steps:,} env steps in {wall:.1f} s: {env_steps / wall:,.0f} env steps/s "
          f"(torch {torch.__version__}, {torch.get_num_threads()} threads, {a.env})")


def child_env(threads: int) -> dict[str, str]:
    """A measuring subprocess's environment: torch's threads and numba's (envs.combat.core follows OMP_NUM_THREADS)."""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    return {**env, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}


def micro_in(tree: str, threads: int, a: argparse.Namespace) -> dict:
    """The micro mode's RESULT, run as a subprocess of this script on ``tree``'s vbc.py; its report to stderr."""
    cmd = [sys.executable, HERE, "--tree", tree, "--threads", str(threads), "--seconds", str(a.seconds), "--env", a.env]
    out = subprocess.run(cmd, cwd=tree, env=child_env(threads), stdout=subprocess.PIPE, text=True, check=True).stdout
    for line in out.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line.removeprefix("RESULT "))
        print("    " + line, file=sys.stderr)
    raise RuntimeError(f"no RESULT line from the micro benchmark on {tree}")


def end_to_end(tree: str, seeds: tuple[int, ...], threads: int, a: argparse.Namespace, tmp: str) -> list[float]:
    """steps/s of vbc.py runs started together in ``tree``, from each run's metrics.csv (its own throughput,
    evaluation and checkpoints included)."""
    runs = []
    try:
        for seed in seeds:
            run_dir = tempfile.mkdtemp(dir=tmp, prefix="run_")
            log = open(os.path.join(run_dir, "log.txt"), "w")  # closed in the finally below
            cmd = [sys.executable, "vbc.py", "--env", a.env, "--seed", str(seed), "--total-timesteps",
                   str(a.e2e_steps), "--run-dir", run_dir]
            runs.append((subprocess.Popen(cmd, cwd=tree, env=child_env(threads), stdout=log, stderr=log), run_dir, log))
        for proc, _, log in runs:
            if proc.wait() != 0:
                log.flush()
                with open(log.name) as f:
                    raise RuntimeError(f"vbc.py in {tree} failed (exit {proc.returncode}):\n{f.read()[-2000:]}")
    finally:  # a failed run or Ctrl-C: stop the others too
        for proc, _, log in runs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            log.close()
    rates = []
    for _, run_dir, _ in runs:
        (folder,) = [d for d in os.listdir(run_dir) if os.path.isdir(os.path.join(run_dir, d))]
        with open(os.path.join(run_dir, folder, "metrics.csv"), newline="") as f:
            rates.append(float(list(csv.DictReader(f))[-1]["steps_per_second"]))
    return rates


def micro_figures(label: str, tree: str, a: argparse.Namespace, figures: dict[str, float]) -> None:
    """The micro figures at one and two threads into ``figures``, keeping the better of this and
    an earlier pass (the machine's speed drifts over minutes: passes alternate between the trees)."""
    for threads in (1, 2):
        print(f"[{label}] micro benchmark, {threads} thread(s), on {tree}", file=sys.stderr)
        result = micro_in(tree, threads, a)
        figures[f"acting {threads}"] = max(result["acting"], figures.get(f"acting {threads}", 0.0))
        for name, ms in result["grad_ms"].items():
            figures[f"{name} {threads}"] = min(ms, figures.get(f"{name} {threads}", math.inf))


def end_to_end_figures(label: str, tree: str, a: argparse.Namespace, tmp: str, figures: dict[str, float]) -> None:
    """The end-to-end figures (unless --skip-e2e) into ``figures``."""
    if not a.skip_e2e:
        print(f"[{label}] end to end ({a.e2e_steps:,} steps): two runs side by side, one thread each", file=sys.stderr)
        figures["e2e seed 1"], figures["e2e seed 2"] = end_to_end(tree, (1, 2), 1, a, tmp)
        figures["e2e mean"] = (figures["e2e seed 1"] + figures["e2e seed 2"]) / 2
        print(f"[{label}] end to end ({a.e2e_steps:,} steps): one run alone, two threads", file=sys.stderr)
        (figures["e2e alone"],) = end_to_end(tree, (1,), 2, a, tmp)


def measures() -> list[tuple[str, str, bool, tuple[str, Callable[[float, float], bool]] | None]]:
    """(figure key, measure, a throughput (else ms), the issue's target and its test on (baseline, new) or None)."""
    side_by_side, faster = "end to end, 2 side by side, 1 thread each", (">= 5x", lambda b, n: n >= 5 * b)
    rows = [("e2e seed 1", f"{side_by_side}: seed 1 (steps/s)", True, None),
            ("e2e seed 2", f"{side_by_side}: seed 2 (steps/s)", True, None),
            ("e2e mean", f"{side_by_side}: mean (steps/s)", True, faster),
            ("e2e alone", "end to end, 1 run alone, 2 threads (steps/s)", True, faster)]
    for t in (1, 2):
        rows += [(f"acting {t}", f"acting, {t} thread(s) (env steps/s)", True, (">= 20,000", lambda b, n: n >= 2e4)),
                 (f"vdn {t}", f"gradient step VDN, {t} thread(s) (ms)", False, ("<= 30 ms", lambda b, n: n <= 30)),
                 (f"qmix {t}", f"gradient step QMIX, {t} thread(s) (ms)", False, ("<= 30 ms", lambda b, n: n <= 30)),
                 (f"vbc {t}", f"gradient step VBC+VDN, {t} thread(s) (ms)", False, None)]
    return rows


def print_comparison(base: dict[str, float], new: dict[str, float], a: argparse.Namespace) -> None:
    rows = [("measure", f"baseline {a.baseline}", "new", "ratio", "target")]
    for key, measure, rate, target in measures():
        if key in base:  # (no end-to-end figures with --skip-e2e)
            b, n = base[key], new[key]
            shown = (f"{b:,.0f}", f"{n:,.0f}") if rate else (f"{b:.1f}", f"{n:.1f}")
            met = f"{target[0]}: {'met' if target[1](b, n) else 'not met'}" if target else ""
            rows.append((measure, *shown, f"{n / b if rate else b / n:.2f}x", met))
    print()
    print_table(rows, a.markdown)
    print("ratio: new/baseline for throughputs, baseline/new for ms (above 1: the new tree is faster)")


def baseline(a: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory(prefix="vbc_baseline_") as tmp:
        tree = os.path.join(tmp, "tree")
        try:
            subprocess.run(["git", "worktree", "add", "--detach", tree, a.baseline], cwd=ROOT, check=True,
                           stdout=subprocess.DEVNULL)
            base, new = {}, {}
            for _ in range(2):  # alternating, so that a drift of the machine's speed favours neither
                micro_figures(f"baseline {a.baseline}", tree, a, base)
                micro_figures("new: this tree", ROOT, a, new)
            end_to_end_figures(f"baseline {a.baseline}", tree, a, tmp, base)
            end_to_end_figures("new: this tree", ROOT, a, tmp, new)
        finally:  # also on an error or Ctrl-C
            subprocess.run(["git", "worktree", "remove", "--force", tree], cwd=ROOT, capture_output=True)
            subprocess.run(["git", "worktree", "prune"], cwd=ROOT, capture_output=True)
    print_comparison(base, new, a)


def main() -> None:
    global vbc, envs
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="3s_vs_4z")
    parser.add_argument("--seconds", type=float, default=5.0, help="micro: seconds per measurement")
    parser.add_argument("--threads", type=int, help="torch.set_num_threads(N) (default: torch's own)")
    parser.add_argument("--profile", action="store_true", help="time the phases of a default training run")
    parser.add_argument("--profile-steps", type=int, default=100_000, help="env steps of the profiled run")
    parser.add_argument("--markdown", action="store_true",
                        help="print the table as Markdown (for results/training_speed/README.md)")
    parser.add_argument("--baseline", metavar="REF", help="compare this tree with git ref REF (e.g. b6a152f)")
    parser.add_argument("--skip-e2e", action="store_true", help="baseline: without the end-to-end runs")
    parser.add_argument("--e2e-steps", type=int, default=300_000, help="baseline: env steps of each end-to-end run")
    parser.add_argument("--tree", default=ROOT, help=argparse.SUPPRESS)  # where vbc.py and envs/ are imported from
    a = parser.parse_args()
    a.tree = os.path.abspath(a.tree)
    if a.threads is not None:
        torch.set_num_threads(a.threads)
    if a.baseline:
        return baseline(a)  # measured in subprocesses, each importing its own tree
    sys.path.insert(0, a.tree)
    vbc, envs = importlib.import_module("vbc"), importlib.import_module("envs")
    if a.profile:
        profile(a)
    else:
        micro(a)


if __name__ == "__main__":
    main()
