#!/usr/bin/env bash
# Every figure and table in results/, from the run folders in results/runs (made by run_grid.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
runs="--runs results/runs"
# These battles ran under SMAClite's idle rule and on open maps, the simulator's defaults until
# December 2026 (README, "Mechanics"); their runs say so in args.json and are named by the options
# that differ from today's defaults: 3m[auto_acquire=false], 2s3z[auto_acquire=false,terrain=false]
# (3m and 3s_vs_4z have no terrain, so nothing to say about it).
combat=("3m[auto_acquire=false]" "2s3z[auto_acquire=false,terrain=false]" "3s_vs_4z[auto_acquire=false]")
curves="python eval/plot_curves.py $runs --smooth 5"
$curves --envs "${combat[@]}" --out results/win_rate
$curves --envs "${combat[@]}" --metric return --out results/return
$curves --envs "${combat[@]}" --metric beta --out results/beta_curves
$curves --envs navigation --metric distance --out results/navigation_distance
# The runs made since the default became StarCraft II's idle rule (one seed each; those on terrain
# maps before terrain became the default say terrain=false).
python eval/plot_curves.py --runs results/runs_auto_acquire --smooth 5 --envs 3s_vs_4z "2s3z[terrain=false]" \
  "MMM[terrain=false]" 3s5z 6h_vs_8z "6z_vs_24zerg[terrain=false]" 6z_vs_24zerg 3m --out results/win_rate_sc2_rule
python eval/beta_table.py $runs --envs "${combat[@]}" --out results/beta_table
python eval/claims.py $runs --envs "${combat[@]}" --out results/claims  # each of the paper's claims, Welch-tested
python eval/mpe_table.py $runs --out results/mpe_table
# What attack-move alone wins, on open maps as the runs above had them ...
python eval/scripted_battles.py --no-auto-acquire --no-terrain --out results/scripted_battles
# ... and standing still where idle agents fight back (StarCraft II's rule, the default)
python eval/scripted_battles.py --team stop --no-terrain --out results/stop_battles_auto_acquire
# Figures of single trained models: seed 1 of VBC+VDN and VBC+QMIX of one scenario in one run folder.
for env in "${combat[@]}"; do bash results/single_model_figures.sh "$env" results/runs results; done
# 3s5z from its models trained with --train-every-episodes 2 (README, "The big maps learn ...").
bash results/single_model_figures.sh "3s5z[auto_acquire=false,terrain=false]" results/runs_train_every_2 results
