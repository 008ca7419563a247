#!/usr/bin/env bash
# Every figure and table in results/, from the run folders in results/runs (made by run_grid.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
runs="--runs results/runs"
# These battles ran under SMAClite's idle rule, the simulator's default until December 2026 (README,
# "Mechanics"); their runs say so in args.json and are named e.g. 2s3z[auto_acquire=false].
smaclite="[auto_acquire=false]"
combat=("3m$smaclite" "2s3z$smaclite" "3s_vs_4z$smaclite")
curves="python eval/plot_curves.py $runs --smooth 5"
$curves --envs "${combat[@]}" --out results/win_rate
$curves --envs "${combat[@]}" --metric return --out results/return
$curves --envs "${combat[@]}" --metric beta --out results/beta_curves
$curves --envs navigation --metric distance --out results/navigation_distance
# The runs made since the default became StarCraft II's idle rule (one seed each).
python eval/plot_curves.py --runs results/runs_auto_acquire --smooth 5 --envs 3s_vs_4z 2s3z MMM 6h_vs_8z 6z_vs_24zerg \
  --out results/win_rate_sc2_rule
python eval/beta_table.py $runs --envs "${combat[@]}" --out results/beta_table
python eval/claims.py $runs --envs "${combat[@]}" --out results/claims  # each of the paper's claims, Welch-tested
python eval/mpe_table.py $runs --out results/mpe_table
python eval/scripted_battles.py --no-auto-acquire --out results/scripted_battles  # what attack-move alone wins
# ... and standing still where idle agents fight back (StarCraft II's rule, the default)
python eval/scripted_battles.py --team stop --out results/stop_battles_auto_acquire
# Figures of single trained models: seed 1 of VBC+VDN and VBC+QMIX of one scenario in one run folder.
single_model_figures() {
  local env=$1 root=$2 name=${1%%"$smaclite"} vdn qmix
  vdn=$(python eval/runs.py --runs "$root" "$env" vbc_vdn 1)/model.pt
  qmix=$(python eval/runs.py --runs "$root" "$env" vbc_qmix 1)/model.pt
  python eval/plot_beta_episode.py --models "$vdn" "$qmix" --out "results/beta_episode_$name"
  python eval/render_battles.py --model "$vdn" --out "results/battle_$name"
  python eval/tradeoff.py --checkpoint "$vdn" --out "results/tradeoff_$name"
}
for env in "${combat[@]}"; do single_model_figures "$env" results/runs; done
# 3s5z from its models trained with --train-every-episodes 2 (README, "The big maps learn ...").
single_model_figures "3s5z$smaclite" results/runs_train_every_2
