#!/usr/bin/env bash
# How vbc.py's DEFAULTS thresholds are tuned for one scenario: train VBC+VDN and VBC+QMIX (seed 1)
# to the budget (runs already there are reused, cut or shorter ones trained on to it), then play
# each model over a (delta1, delta2) grid, 128 test battles per setting, and print
# eval/tradeoff.py's recommended setting: the lowest beta within one standard error of the best
# win rate (of the best mean return where no setting wins a battle).
#   bash scripts/tune_thresholds.sh ENV [TOTAL_TIMESTEPS]        (default 2M steps)
# RUN_DIR (default results/tuning/runs) and OUT_DIR (default results/tuning) say where runs and
# sweeps go; a sweep is written to OUT_DIR/ENV_METHOD$SUFFIX, and an existing one is kept unless
# OVERWRITE=1: re-tuning a row, move the sweep it replaces to results/tuning/history/ first
# (results/tuning/README.md). VBC_ARGS adds vbc.py flags to new runs, written with '=':
# VBC_ARGS="--train-every-episodes=2".
set -euo pipefail
cd "$(dirname "$0")/.."
env=${1:?usage: bash scripts/tune_thresholds.sh ENV [TOTAL_TIMESTEPS]}
steps=${2:-2000000}
run_dir=${RUN_DIR:-results/tuning/runs}
out_dir=${OUT_DIR:-results/tuning}
suffix=${SUFFIX:-}
mkdir -p "$out_dir"
for method in vbc_vdn vbc_qmix; do  # before hours of training: a sweep already made is kept
  if [[ -e "$out_dir/${env}_${method}${suffix}.csv" && ${OVERWRITE:-0} != 1 ]]; then
    echo "error: $out_dir/${env}_${method}${suffix}.csv exists; give SUFFIX=... or OVERWRITE=1" >&2
    exit 1
  fi
done
python eval/run_experiments.py --envs "$env" --methods vbc_vdn vbc_qmix --seeds 1 --total-timesteps "$steps" \
  --run-dir "$run_dir" --vbc-args="${VBC_ARGS:-}"
for method in vbc_vdn vbc_qmix; do
  run=$(python eval/runs.py --runs "$run_dir" "$env" "$method" 1)
  python eval/tradeoff.py --checkpoint "$run/model.pt" --episodes 128 --out "$out_dir/${env}_${method}${suffix}" \
    --delta1 0.01 0.03 0.06 0.1 0.3 1 --delta2 1e-5 3e-5 1e-4 3e-4 1e-3 3e-3 1e-2
done
