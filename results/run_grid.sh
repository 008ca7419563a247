#!/usr/bin/env bash
# The grid behind results/: every (env, method, seed) trained by eval/run_experiments.py, two runs
# at once with one thread each on a 2-core machine. Budgets are what one working session allowed
# (see README "Reproduction report"); running this again skips finished runs and resumes cut ones.
set -uo pipefail
cd "$(dirname "$0")/.."
runner="python eval/run_experiments.py --seeds 3 --run-dir results/runs"
# A failed run does not stop the grid; the next invocation of this script resumes it.
short="--eval-interval=10000 --epsilon-anneal-steps=50000"
# The battles ran under SMAClite's idle rule and on open maps, the simulator's defaults when they
# were trained (only 2s3z of these maps has terrain).
smaclite="--env-kwargs='{\"auto_acquire\": false}'"
smaclite_open="--env-kwargs='{\"auto_acquire\": false, \"terrain\": false}'"
$runner --envs 3m --total-timesteps 250000 --vbc-args="$short $smaclite"
$runner --envs navigation --total-timesteps 100000 --vbc-args="$short"
# 2s3z: first trained to 400k, then extended to 1.4M and to 2M by rerunning with the larger budget (--resume)
$runner --envs 2s3z --total-timesteps 2000000 --vbc-args="$smaclite_open"
# 3s_vs_4z: first trained to 600k, then extended to 2M by rerunning with the larger budget (--resume)
$runner --envs 3s_vs_4z --total-timesteps 2000000 --vbc-args="$smaclite"
$runner --envs predator_prey --total-timesteps 50000 --vbc-args="$short"
