"""Reading the run folders that vbc.py leaves behind: the one place that knows their layout.

A run folder holds ``args.json`` (the run's resolved settings), ``metrics.csv`` (one row per
evaluation, columns ``vbc.METRIC_FIELDS``), ``checkpoint.pt`` (all training state but the
replay buffer, whose episodes are in ``replay/``) and ``model.pt`` (networks only). A run is
known by (env, method, seed), its method being the ``exp_name`` (by default the paper's name
of the --comm/--mixer pair: ``vbc.method_name``).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import re
import sys
from dataclasses import dataclass, field, replace

import numpy as np

# The repository root, for `python eval/runs.py` (the shell scripts' way to find a run's folder).
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
import vbc  # noqa: E402

# The methods of the paper in the order its figures list them (vbc.METHODS): their vbc.py flags and labels.
METHODS: dict[str, list[str]] = {m.name: m.flags for m in vbc.METHODS}
LABELS: dict[str, str] = {m.name: m.label for m in vbc.METHODS}


@dataclass
class Run:
    path: str
    env: str
    method: str
    seed: int
    args: dict
    metrics: dict[str, np.ndarray] = field(repr=False)

    @property
    def env_steps(self) -> int:
        """Environment steps reached at the last evaluation (0 before the first)."""
        steps = self.metrics.get("env_steps")
        return int(steps[-1]) if steps is not None and len(steps) else 0

    @property
    def key(self) -> tuple[str, str, int]:
        return self.env, self.method, self.seed

    def file(self, name: str) -> str | None:
        path = os.path.join(self.path, name)
        return path if os.path.isfile(path) else None

    @property
    def tested(self) -> bool:
        """Whether the run has the final test vbc.py makes at its end (test.json at its last
        evaluation), or was trained with --test-episodes 0 and needs none."""
        episodes = self.args.get("test_episodes", 0)
        return not episodes or vbc.has_final_test(self.path, self.env_steps, episodes)

    @functools.cached_property
    def calibration(self) -> dict | None:
        """eval/calibrate.py's results for the run (calibration.json, read once), or None."""
        path = self.file("calibration.json")
        if path is None:
            return None
        with open(path) as f:
            return json.load(f)

    @functools.cached_property
    def test(self) -> dict | None:
        """The final test's figures (test.json, read once), or None."""
        path = self.file("test.json")
        if path is None:
            return None
        with open(path) as f:
            return json.load(f)


def read_metrics(path: str) -> dict[str, np.ndarray]:
    """metrics.csv as one float array per column; rows cut short by a killed run are skipped."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return {}
        rows = []
        for row in reader:
            try:
                values = [float(v) for v in row]
            except ValueError:
                continue
            if len(values) == len(header):
                rows.append(values)
    table = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {name: table[:, i] for i, name in enumerate(header)}


def env_key(env: str, env_kwargs: str | None) -> str:
    """How runs name their env: the env, plus the options it ran with that differ from the env's
    defaults, e.g. ``2s3z[auto_acquire=false]`` (a battle under SMAClite's idle rule) or
    ``predator_prey[team="prey"]``: such runs are experiments of their own. A value that plays the
    same battle as the default is no difference (``envs.same_battle``)."""
    options = json.loads(env_kwargs) if env_kwargs else {}
    if not options:  # most runs: no need to look the env's defaults up
        return env
    try:
        defaults = envs.default_options(env)
    except ValueError:  # an env this checkout does not know: every option counts
        defaults = {}
    # Compact JSON: a name without spaces passes through the shell's word lists whole.
    changed = [f"{k}={json.dumps(v, separators=(',', ':'))}" for k, v in sorted(options.items())
               if k not in defaults or not envs.same_battle(env, k, v, defaults[k])]
    return f"{env}[{','.join(changed)}]" if changed else env


def scenario_of(key: str) -> str:
    """The env of an ``env_key``, without its options."""
    return key.split("[", 1)[0]


def file_name(key: str) -> str:
    """An ``env_key`` as part of a file name: its options without quotes or brackets, e.g.
    ``MMM_unit_figures=ladder`` for ``MMM[unit_figures="ladder"]``."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", key.replace('"', "")).strip("_")


def is_battle(key: str) -> bool:
    """Whether an ``env_key`` is one of the simulator's battles (else a particle world, which nobody wins)."""
    return scenario_of(key) in envs.combat_names()


def read_run(path: str) -> Run | None:
    """The run in folder ``path``, or None when it is not a vbc.py run folder."""
    args_path, metrics_path = os.path.join(path, "args.json"), os.path.join(path, "metrics.csv")
    if not (os.path.isfile(args_path) and os.path.isfile(metrics_path)):
        return None
    try:
        with open(args_path) as f:
            args = json.load(f)
        metrics = read_metrics(metrics_path)
    except (OSError, ValueError):
        return None
    try:
        env = envs.canonical_name(args["env"])
    except ValueError:
        env = args["env"]
    env = env_key(env, args.get("env_kwargs"))
    return Run(path=path, env=env, method=args.get("exp_name") or "unnamed", seed=int(args["seed"]), args=args,
               metrics=metrics)


def find_runs(roots: list[str] | tuple[str, ...] | str) -> list[Run]:
    """Every run folder directly inside the ``roots``; where one (env, method, seed) was run more
    than once (a restart), the most advanced of them. Sorted by env, method order, seed."""
    if isinstance(roots, str):
        roots = [roots]
    best: dict[tuple[str, str, int], Run] = {}
    for root in roots:
        if not os.path.isdir(root):
            continue
        for name in sorted(os.listdir(root)):
            run = read_run(os.path.join(root, name))
            if run is not None and (run.key not in best or run.env_steps > best[run.key].env_steps):
                best[run.key] = run
    order = {m: i for i, m in enumerate(METHODS)}
    return sorted(best.values(), key=lambda r: (r.env, order.get(r.method, len(order)), r.method, r.seed))


def run_path(roots: list[str] | tuple[str, ...] | str, env: str, method: str, seed: int) -> str:
    """The folder of run (env, method, seed) under ``roots``, the one ``find_runs`` keeps (the
    most advanced restart); ValueError naming what was found when there is none."""
    scenario = scenario_of(env)
    canonical = envs.canonical_name(scenario) + env[len(scenario):]
    runs = find_runs(roots)
    for run in runs:
        if run.key == (canonical, method, seed):
            return run.path
    found = sorted({f"{r.method} seed {r.seed}" for r in runs if r.env == canonical}) or ["none"]
    raise ValueError(f"no run of {method} seed {seed} on {canonical} in {roots}; runs there on {canonical}: "
                     f"{', '.join(found)}")


def label(method: str) -> str:
    return LABELS.get(method, method)


def counted(n: int, noun: str) -> str:
    """'1 seed', '3 seeds': a count and its noun, for titles and notes."""
    return f"{n} {noun}{'s' * (n != 1)}"


# ----------------------------------------------------------------------------- statistics over seeds

def mean_ci(samples: np.ndarray, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its two-sided Student-t confidence interval,
    mean +- t_{(1+c)/2, n-1} * s / sqrt(n) with s the sample standard deviation. With a single
    seed there is no interval: low = high = mean."""
    from scipy import stats

    samples = np.asarray(samples, dtype=float)
    n = samples.shape[0]
    mean = samples.mean(axis=0)
    if n < 2:
        return mean, mean.copy(), mean.copy()
    half = stats.t.ppf((1 + confidence) / 2, n - 1) * samples.std(axis=0, ddof=1) / np.sqrt(n)
    return mean, mean - half, mean + half


def aligned(runs: list[Run], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """The runs' ``metric`` on one grid of env steps: every evaluation step up to the point all
    runs reached, each run linearly interpolated onto it (runs with the same --eval-interval
    evaluate at the same steps, so nothing is interpolated then). Returns (steps, values [runs, steps])."""
    usable = [r for r in runs if metric in r.metrics and len(r.metrics["env_steps"])]
    if not usable:
        return np.zeros(0), np.zeros((0, 0))
    end = min(r.metrics["env_steps"][-1] for r in usable)
    steps = np.unique(np.concatenate([r.metrics["env_steps"] for r in usable]))
    steps = steps[steps <= end]
    values = np.stack([np.interp(steps, r.metrics["env_steps"], r.metrics[metric]) for r in usable])
    return steps, values


# --thresholds of the tables: VBC as trained and evaluated (its args.json), or as eval/calibrate.py chose.
THRESHOLDS = ("own", "calibrated")


def calibrated_choice(run: Run, rule: str = "paper") -> dict | None:
    """The setting eval/calibrate.py's ``rule`` chose for the run's final model (its calibration.json),
    or None: no calibration, no such rule, or one made for an earlier model."""
    calibration = run.calibration
    if calibration is None or calibration["validation"]["model_env_steps"] != run.env_steps:
        return None
    return calibration["choices"].get(rule)


def calibrated(run: Run, rule: str = "paper") -> Run:
    """The run with its final test at the thresholds eval/calibrate.py's ``rule`` chose on validation
    battles (its calibration.json, played on the same held-out battles as test.json); a run without
    such a calibration of its final model as it is. The paper's tables are of VBC at tuned thresholds."""
    if run.test is None:
        return run
    tested = replace(run)
    if not vbc.COMMS.get(run.args.get("comm"), vbc.COMMS["none"]).thresholds:
        # No thresholds to choose: the same test, marked so that a table's caption reads alike for every method.
        tested.__dict__["test"] = {**run.test, "thresholds": rule}  # what Run.test would have cached
        return tested
    choice = calibrated_choice(run, rule)
    if choice is None:
        return run
    # A figure the calibration did not play (a calibration.json made before it kept the env's own metrics) is
    # not taken from test.json either: that one was played at other thresholds.
    own_only = set(run.test) - set(choice["test"]) - {"env_steps", "replay_refills"}
    tested.__dict__["test"] = {**{k: v for k, v in run.test.items() if k not in own_only}, **choice["test"],
                               "delta1": choice["delta1"], "delta2": choice["delta2"], "thresholds": rule}
    return tested


def with_thresholds(runs: list[Run], thresholds: str) -> list[Run]:
    """``runs`` with each VBC run's final test at its own thresholds or at its calibrated ones."""
    if thresholds not in THRESHOLDS:
        raise ValueError(f"--thresholds must be one of {', '.join(THRESHOLDS)}, got {thresholds!r}")
    return [calibrated(r) for r in runs] if thresholds == "calibrated" else runs


def load_learner(path: str, thresholds: str = "own", rule: str = "paper") -> tuple[vbc.Learner, vbc.Args]:
    """``vbc.load_learner``, a VBC model playing at its own thresholds or at those eval/calibrate.py's
    ``rule`` chose for its run (the calibration.json beside the model)."""
    learner, run_args = vbc.load_learner(path)
    if thresholds not in THRESHOLDS:
        raise ValueError(f"--thresholds must be one of {', '.join(THRESHOLDS)}, got {thresholds!r}")
    if thresholds == "own" or not vbc.COMMS[run_args.comm].thresholds:
        return learner, run_args
    run = read_run(os.path.dirname(os.path.abspath(path)))
    choice = None if run is None else calibrated_choice(run, rule)
    if choice is None:
        raise ValueError(f"no calibration of this model beside {path!r} (calibration.json, by the {rule} rule): "
                         "run eval/calibrate.py on its runs first")
    learner.args = run_args = replace(run_args, delta1=choice["delta1"], delta2=choice["delta2"])
    return learner, run_args


def uses_final_test(run: Run, metric: str, up_to: float = math.inf) -> bool:
    """Whether ``final_value`` takes the run's final test: it has one (test.json) of ``metric`` at
    its last evaluation, and that is at or before ``up_to``."""
    test = run.test
    return test is not None and metric in test and test["env_steps"] == run.env_steps <= up_to


def final_value(run: Run, metric: str, last: int, up_to: float = math.inf) -> float:
    """A run's ``metric`` at the end of training: its final test on the held-out battles where
    ``uses_final_test``, else the mean of its last ``last`` evaluations at or before env step ``up_to``
    (runs of an older vbc.py, or trained past ``up_to``)."""
    if uses_final_test(run, metric, up_to):
        return float(run.test[metric])
    values = run.metrics.get(metric)
    if values is None or not len(values):
        return float("nan")
    values = values[run.metrics["env_steps"] <= up_to]
    return float(np.mean(values[-last:])) if len(values) else float("nan")


def final_values(runs: list[Run], metric: str, last: int, up_to: float = math.inf) -> np.ndarray:
    """``final_value`` of each run, as an array."""
    return np.array([final_value(r, metric, last, up_to) for r in runs])


def end_of_training(runs: list[Run], last: int, metric: str = "win_rate", up_to: float = math.inf) -> str:
    """What ``final_value`` gives for these runs, for a table's caption."""
    tested = sum(uses_final_test(r, metric, up_to) for r in runs)
    episodes = sorted({r.test["episodes"] for r in runs if uses_final_test(r, metric, up_to)})
    test = f"its final test ({'/'.join(map(str, episodes))} held-out battles)"
    rules = sorted({r.test["thresholds"] for r in runs if uses_final_test(r, metric, up_to) and "thresholds" in r.test})
    if rules:
        test += f", VBC at the thresholds eval/calibrate.py's {'/'.join(rules)} rule chose"
    if tested == len(runs):
        return test
    if tested == 0:
        return f"mean of its last {last} evaluations"
    return f"{test} where it has one ({tested} of {len(runs)} runs), else the mean of its last {last} evaluations"


def group(runs: list[Run], env_order: tuple[str, ...] | list[str] = ()) -> dict[str, dict[str, list[Run]]]:
    """runs by env (in ``env_order`` where given, the rest after it), then by method (orders kept)."""
    grouped: dict[str, dict[str, list[Run]]] = {}
    for run in runs:
        grouped.setdefault(run.env, {}).setdefault(run.method, []).append(run)
    rank = {env: i for i, env in enumerate(env_order)}
    return dict(sorted(grouped.items(), key=lambda item: rank.get(item[0], len(rank))))


def summarize(runs: list[Run], metrics: tuple[str, ...], last: int, env_order: tuple[str, ...] = ()) -> list[dict]:
    """One row per (env, method): for each metric the end-of-training mean over seeds (each run
    giving its ``final_value`` up to ``env_steps``: its final test, or the mean of its last ``last``
    evaluations) as ``metric`` and the 95% half-width as ``metric_ci``; plus ``seeds``, ``env_steps``,
    the fewest steps any of the seeds reached (a seed trained further, say for tuning, is compared
    at the others' budget), and ``source``, what each run gave (``end_of_training``)."""
    if last < 1:
        raise ValueError(f"--last must be >= 1, got {last}")
    rows = []
    for env, by_method in group(runs, env_order).items():
        for method, method_runs in by_method.items():
            end = min(r.env_steps for r in method_runs)
            row = {"env": env, "method": method, "seeds": len(method_runs), "env_steps": end,
                   "source": end_of_training(method_runs, last, metrics[0], end)}
            for metric in metrics:
                mean, _, high = mean_ci(final_values(method_runs, metric, last, end))
                row[metric], row[f"{metric}_ci"] = float(mean), float(high - mean)
            rows.append(row)
    return rows


def write_rows(rows: list[dict], path: str) -> None:
    """rows as a CSV file: a column for every key of any row (in order of appearance), empty
    where a row lacks it."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for row in rows for k in row)), restval="")
        writer.writeheader()
        writer.writerows(rows)


def write_table(text: str, rows: list[dict], out: str) -> None:
    """A table as ``<out>.md`` (``text``) and ``<out>.csv`` (``rows``), folders made as needed."""
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out + ".md", "w") as f:
        f.write(text)
    write_rows(rows, out + ".csv")


def save_figure(fig, out: str) -> None:
    """A matplotlib figure as ``<out>.png`` and ``<out>.svg`` (folders made as needed), then closed.

    The same figure gives the same bytes: the SVG carries no date and its element ids come from a fixed
    salt, so redrawing committed figures from unchanged runs leaves them unchanged.
    """
    import matplotlib.pyplot as plt

    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.tight_layout()
    with plt.rc_context({"svg.hashsalt": "vbc"}):
        for ext in ("png", "svg"):
            fig.savefig(f"{out}.{ext}", dpi=120, metadata={"Date": None})
    plt.close(fig)


def main() -> None:
    """For shell scripts: print one run's folder (``python eval/runs.py --runs DIR ENV METHOD SEED``), or
    which of some envs have runs (``python eval/runs.py --runs DIR --present ENV ...``), in the order given."""
    import argparse

    parser = argparse.ArgumentParser(description="print the folder of one run (the most advanced restart), or "
                                                 "with --present the envs given that have runs")
    parser.add_argument("--runs", action="append", help="a folder holding run folders (repeatable; default runs)")
    parser.add_argument("--present", nargs="+", metavar="ENV", help="print those of these envs that have runs")
    parser.add_argument("--file-name", metavar="ENV", help="print ENV as part of a file name (file_name)")
    parser.add_argument("env", nargs="?")
    parser.add_argument("method", nargs="?", help=f"one of {', '.join(METHODS)} (or another --exp-name)")
    parser.add_argument("seed", nargs="?", type=int)
    args = parser.parse_args()
    roots = args.runs or ["runs"]
    if args.file_name:
        print(file_name(args.file_name))
        return
    if args.present:
        found = {run.env for run in find_runs(roots)}
        print(" ".join(env for env in args.present if env in found))
        return
    if args.seed is None:
        parser.error("give ENV METHOD SEED, or --present ENV ...")
    try:
        print(run_path(roots, args.env, args.method, args.seed))
    except ValueError as error:
        raise SystemExit(f"error: {error}") from None


if __name__ == "__main__":
    main()
