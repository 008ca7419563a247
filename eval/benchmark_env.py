"""Throughput of the combat simulator with random valid actions.

    python eval/benchmark_env.py                        # every paper scenario, batch 1, 64, 1024
    python eval/benchmark_env.py --scenarios 2s3z --batch-sizes 1024 --seconds 5
    python eval/benchmark_env.py --no-terrain           # open maps (terrain checks skipped)

Prints agent-steps per second (env steps x agents) and env-steps per second for each
scenario and batch size. Observation, state and mask building and the auto-reset of finished
battles are included; drawing the random actions is not (it is timed separately and
subtracted, since a learner brings its own actions). The first call compiles the numba
kernels (cached on disk afterwards) and is not timed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs.combat import PAPER_SCENARIOS, CombatEnv  # noqa: E402


def random_valid_actions(rng: np.random.Generator, avail: np.ndarray) -> np.ndarray:
    """One uniformly random available action per agent: argmax of noise over the mask."""
    return np.argmax(rng.random(avail.shape) * avail, axis=-1)


def measure(scenario: str, num_envs: int, seconds: float, seed: int = 0, terrain: bool = True) -> dict[str, float]:
    env = CombatEnv(scenario, num_envs=num_envs, seed=seed, terrain=terrain)
    rng = np.random.default_rng(seed)
    _, _, avail = env.reset(seed=seed)
    _, _, avail, _, _, _ = env.step(random_valid_actions(rng, avail))  # warm-up (compilation)
    steps, action_time, start = 0, 0.0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        actions = random_valid_actions(rng, avail)
        action_time += time.perf_counter() - t0
        _, _, avail, _, _, _ = env.step(actions)
        steps += 1
    env_time = time.perf_counter() - start - action_time
    env_steps = steps * num_envs
    return {"env_steps_per_s": env_steps / env_time, "agent_steps_per_s": env_steps * env.n_agents / env_time,
            "episodes": env.reset_count - num_envs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=list(PAPER_SCENARIOS))
    parser.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 64, 1024])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--no-terrain", action="store_true", help="open maps instead of the maps' terrain")
    args = parser.parse_args()
    import numba

    maps = "open maps" if args.no_terrain else "the maps' terrain"
    print(f"numba threads: {numba.get_num_threads()}, cores: {os.cpu_count()}, {maps}")
    print(f"{'scenario':<14}{'batch':>7}{'agent-steps/s':>16}{'env-steps/s':>14}{'episodes':>10}")
    for scenario in args.scenarios:
        for num_envs in args.batch_sizes:
            r = measure(scenario, num_envs, args.seconds, terrain=not args.no_terrain)
            print(f"{scenario:<14}{num_envs:>7}{r['agent_steps_per_s']:>16,.0f}{r['env_steps_per_s']:>14,.0f}"
                  f"{r['episodes']:>10,}", flush=True)


if __name__ == "__main__":
    main()
