#!/usr/bin/env bash
# The grid again, under the simulator's defaults since December 2026: StarCraft II's idle rule (idle
# agents fight back) and the maps' terrain (of these maps only 2s3z has any). All six methods,
# 3 seeds, vbc.py's defaults, two runs at once with one thread each on a 2-core machine; the
# budgets are run_grid.sh's. Running this again skips finished runs and resumes cut ones, so it
# can be spread over several sittings; the cheap scenarios come first.
set -uo pipefail
cd "$(dirname "$0")/.."
runner="python eval/run_experiments.py --seeds 3 --run-dir results/runs_sc2_rule"
# A failed run does not stop the grid; the next invocation of this script resumes it.
short="--eval-interval=10000 --epsilon-anneal-steps=50000"
$runner --envs 3m --total-timesteps 250000 --vbc-args="$short"
$runner --envs navigation --total-timesteps 100000 --vbc-args="$short"
$runner --envs predator_prey --total-timesteps 50000 --vbc-args="$short"
$runner --envs 3s_vs_4z --total-timesteps 2000000
$runner --envs 2s3z --total-timesteps 2000000
