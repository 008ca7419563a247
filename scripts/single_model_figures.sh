#!/usr/bin/env bash
# Figures of single trained models, seed 1 of VBC+VDN and VBC+QMIX of one scenario in one folder of
# runs: g_t / R over an episode (both), a battle as GIF and frames, and the threshold trade-off
# (VBC+VDN), written as OUT_DIR/{beta_episode,battle,tradeoff}_NAME, NAME the scenario without its
# [options]. Used by scripts/make_figures.sh.
#   bash scripts/single_model_figures.sh ENV RUN_ROOT OUT_DIR
set -euo pipefail
cd "$(dirname "$0")/.."
env=${1:?usage: bash scripts/single_model_figures.sh ENV RUN_ROOT OUT_DIR}
root=${2:?usage: bash scripts/single_model_figures.sh ENV RUN_ROOT OUT_DIR}
out=${3:?usage: bash scripts/single_model_figures.sh ENV RUN_ROOT OUT_DIR}
name=${env%%"["*}
vdn=$(python eval/runs.py --runs "$root" "$env" vbc_vdn 1)/model.pt
qmix=$(python eval/runs.py --runs "$root" "$env" vbc_qmix 1)/model.pt
python eval/plot_beta_episode.py --models "$vdn" "$qmix" --out "$out/beta_episode_$name"
python eval/render_battles.py --model "$vdn" --out "$out/battle_$name"
python eval/tradeoff.py --checkpoint "$vdn" --out "$out/tradeoff_$name"
