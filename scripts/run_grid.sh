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
#               (the thresholds are today's rows; its runs' args.json have those of their time);
#   fidelity_3m all six methods on 3m, 3 seeds, under StarCraft II's clock, fresh evaluation battles
#               and final tests, then each VBC run calibrated (the paper's rule, a 0.05 budget and
#               SchedNet's beta / 2 and / 10), into results/fidelity_3m/runs/;
#   lambda      VBC+VDN with lambda x0, x0.5 and x2 of the scenario's default on 3m (x1: fidelity_3m's
#               runs, 250k steps) and x0, x0.5, x1, x2 on 2s3z (500k steps: what one session's time
#               allowed), 3 seeds, into results/lambda/runs_x*/, then each model calibrated;
#   paper [1|2] the paper's experiment (results/paper/README.md): the six maps at the paper's budgets,
#               then navigation and predator-prey, all six methods, into results/paper/runs/; stage 1
#               trains seeds 1-3, stage 2 seeds 4-5. As each map's runs finish, its VBC runs are
#               calibrated and the final models of VBC, FC and SchedNet tested with messages lost.
#               DRY_RUN=1 prints the plan instead: runs, env steps and hours per map at the speed
#               measured here (results/paper/runs_speed_probe/, runs_budget_probe/ and the runs themselves);
#               CALIBRATE_ARGS and ROBUSTNESS_ARGS add flags to calibrate.py and robustness.py.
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
  fidelity_3m|lambda|paper) ;;
  *) echo "usage: bash scripts/run_grid.sh [grid|first_grid|fidelity_3m|lambda|paper [1|2]]" >&2; exit 2 ;;
esac
short="--eval-interval=10000 --epsilon-anneal-steps=50000"
if [[ $variant == fidelity_3m ]]; then
  run_dir=${RUN_DIR:-results/fidelity_3m/runs}
  python eval/run_experiments.py --seeds 3 --run-dir "$run_dir" --envs 3m --total-timesteps 250000 \
    --vbc-args="$short" || exit 1
  exec python eval/calibrate.py --runs "$run_dir" --envs 3m --beta-budget 0.05 --schednet-fractions 2 10 \
    --out "$run_dir/../calibration"
fi
if [[ $variant == lambda ]]; then
  # lambda x f of vbc.py's DEFAULTS: 3m's 2.0, 2s3z's 4.0. Two queues of one run at a time, side by
  # side: one runner per set of 3 seeds would leave a core idle while its third seed runs.
  sets=("3m 250000 0 x0" "3m 250000 1 x0.5" "3m 250000 4 x2" "2s3z 500000 0 x0" "2s3z 500000 2 x0.5"
        "2s3z 500000 4 x1" "2s3z 500000 8 x2")
  queue() {
    for i in "$@"; do
      read -r env steps lambda name <<< "${sets[$i]}"
      flags=$([[ $env == 3m ]] && echo "$short" || echo "")
      python eval/run_experiments.py --seeds 3 --jobs 1 --methods vbc_vdn --run-dir "${RUN_DIR:-results/lambda}/runs_$name" \
        --envs "$env" --total-timesteps "$steps" --vbc-args="$flags --lambda-var=$lambda"
    done
  }
  queue 0 2 3 5 &
  queue 1 4 6
  wait
  # beta at fixed thresholds moves with lambda: each model also gets thresholds chosen by the paper's rule.
  for name in x0 x0.5 x1 x2; do
    python eval/calibrate.py --runs "${RUN_DIR:-results/lambda}/runs_$name" --envs 3m 2s3z \
      --out "${RUN_DIR:-results/lambda}/calibration_$name"
  done
  exit 0
fi
if [[ $variant == paper ]]; then
  case ${2:-1} in
    1) seeds="--first-seed 1 --seeds 3" ;;
    2) seeds="--first-seed 4 --seeds 2" ;;
    *) echo "usage: bash scripts/run_grid.sh paper [1|2] (stage 1: seeds 1-3, stage 2: seeds 4-5)" >&2; exit 2 ;;
  esac
  run_dir=${RUN_DIR:-results/paper/runs}
  # The paper's budgets, the cheapest maps first (hours per map: results/paper/README.md).
  maps=("MMM 2000000" "2s3z 4000000" "navigation" "predator_prey" "3s_vs_4z 10000000" "6h_vs_8z 10000000"
        "6z_vs_24zerg 10000000" "3s5z 10000000")
  for map_budget in "${maps[@]}"; do
    read -r env steps <<< "$map_budget"
    case $env in
      # The paper gives no budget here; these are where learning shows on seed 1 (results/paper/README.md).
      navigation|predator_prey)
        steps=${MPE_STEPS:-200000}; flags="--eval-interval=20000 --epsilon-anneal-steps=50000 --train-every-episodes=1" ;;
      *) flags="" ;;
    esac
    # A run cut in one sitting may go on in another whose machine has only its checkpoint.pt (some 1 MB,
    # committed), not its replay files (hundreds of MB): it then refills its buffer (test.json says where).
    runner=(python eval/run_experiments.py --envs "$env" $seeds --total-timesteps "$steps" --run-dir "$run_dir"
            --resume-without-replay --vbc-args="$flags")
    if [[ -n ${DRY_RUN:-} ]]; then  # the plan: runs, env steps and hours at the speed measured here
      "${runner[@]}" --dry-run --speed-from results/paper/runs_speed_probe results/paper/runs_budget_probe results/lambda/runs_x1 | grep -v -E '^  (new|resume|done) '
      continue
    fi
    # A failed run does not stop the grid (the next invocation resumes it), but its map waits for it.
    "${runner[@]}" || continue
    python eval/calibrate.py --runs "$run_dir" --envs "$env" --schednet-fractions 2 10 ${CALIBRATE_ARGS:-} \
      --out "$run_dir/logs/calibration_$env"  # the report's tables are make_figures.sh paper's
    [[ -z $flags ]] || continue  # message loss is tested on the battles (win rates), not the particle worlds
    python eval/robustness.py --runs "$run_dir" --envs "$env" ${ROBUSTNESS_ARGS:-} --out "$run_dir/logs/robustness_$env"
  done
  exit 0
fi
runner="python eval/run_experiments.py --seeds 3 --run-dir $run_dir"
# A failed run does not stop the grid; the next invocation of this script resumes it.
$runner --envs 3m --total-timesteps 250000 --vbc-args="$short $auto_acquire_off"
$runner --envs navigation --total-timesteps 100000 --vbc-args="$short"
$runner --envs predator_prey --total-timesteps 50000 --vbc-args="$short"
# The first grid's 3s_vs_4z was first trained to 600k and its 2s3z to 400k, then 1.4M, then
# extended to 2M by rerunning with the larger budget (which resumes each run from its checkpoint).
$runner --envs 3s_vs_4z --total-timesteps 2000000 --vbc-args="$auto_acquire_off"
$runner --envs 2s3z --total-timesteps 2000000 --vbc-args="$auto_acquire_off_open"
