#!/usr/bin/env bash
# Trains the reproduction grid: every (env, method, seed) by eval/run_experiments.py, two runs at
# once with one thread each on a 2-core machine. Running it again skips finished runs and resumes
# cut ones, so it can be spread over several sittings; the cheap scenarios come first.
#   bash scripts/run_grid.sh [VARIANT]
# VARIANT is
#   grid        (the default) all six methods, 3 seeds, vbc.py's defaults (StarCraft II's idle rule,
#               the maps' terrain), into results/grid/runs/;
#   first_grid  the superseded first grid, under SMAClite's idle rule (auto_acquire off) and on open
#               maps, the simulator's defaults when it ran, into results/history/first_grid/runs/
#               (the thresholds are today's rows; its runs' args.json have those of their time).
# The budgets are what the working sessions allowed (results/REPORT.md); RUN_DIR overrides the folder.
set -uo pipefail
cd "$(dirname "$0")/.."
variant=${1:-grid}
case $variant in
  grid) run_dir=${RUN_DIR:-results/grid/runs}; auto_acquire_off=""; auto_acquire_off_open="" ;;
  first_grid)
    run_dir=${RUN_DIR:-results/history/first_grid/runs}
    auto_acquire_off="--env-kwargs='{\"auto_acquire\": false}'"
    auto_acquire_off_open="--env-kwargs='{\"auto_acquire\": false, \"terrain\": false}'" ;;
  *) echo "usage: bash scripts/run_grid.sh [grid|first_grid]" >&2; exit 2 ;;
esac
runner="python eval/run_experiments.py --seeds 3 --run-dir $run_dir"
# A failed run does not stop the grid; the next invocation of this script resumes it.
short="--eval-interval=10000 --epsilon-anneal-steps=50000"
$runner --envs 3m --total-timesteps 250000 --vbc-args="$short $auto_acquire_off"
$runner --envs navigation --total-timesteps 100000 --vbc-args="$short"
$runner --envs predator_prey --total-timesteps 50000 --vbc-args="$short"
# The first grid's 3s_vs_4z was first trained to 600k and its 2s3z to 400k, then 1.4M, then
# extended to 2M by rerunning with the larger budget (which resumes each run from its checkpoint).
$runner --envs 3s_vs_4z --total-timesteps 2000000 --vbc-args="$auto_acquire_off"
$runner --envs 2s3z --total-timesteps 2000000 --vbc-args="$auto_acquire_off_open"
