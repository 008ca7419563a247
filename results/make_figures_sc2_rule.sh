#!/usr/bin/env bash
# The figures and tables of the grid under today's defaults (results/runs_sc2_rule, made by
# run_grid_sc2_rule.sh), into results/sc2_rule/. While the grid is under way, COMBAT names the
# combat scenarios trained so far and MPE=0 leaves out navigation and predator-prey:
#   COMBAT="3m" bash results/make_figures_sc2_rule.sh
set -euo pipefail
cd "$(dirname "$0")/.."
runs="--runs results/runs_sc2_rule"
out=results/sc2_rule
grid_maps=(3m 3s_vs_4z 2s3z)
read -r -a combat <<< "${COMBAT:-${grid_maps[*]}}"
mkdir -p "$out"
curves="python eval/plot_curves.py $runs --smooth 5 --envs ${combat[*]}"
$curves --out "$out/win_rate"
$curves --metric return --out "$out/return"
$curves --metric beta --out "$out/beta_curves"
python eval/beta_table.py $runs --envs "${combat[@]}" --out "$out/beta_table"
python eval/claims.py $runs --envs "${combat[@]}" --out "$out/claims"
# For scale: what the scripted attack-nearest team wins under the same rules; it needs no runs, so
# it plays all the grid's maps whatever COMBAT says.
python eval/scripted_battles.py --envs "${grid_maps[@]}" --out "$out/scripted_battles"
if [[ ${MPE:-1} == 1 ]]; then
  python eval/plot_curves.py $runs --smooth 5 --envs navigation --metric distance --out "$out/navigation_distance"
  python eval/mpe_table.py $runs --out "$out/mpe_table"
fi
# Single trained models: seed 1 of VBC+VDN and VBC+QMIX.
for env in "${combat[@]}"; do bash results/single_model_figures.sh "$env" results/runs_sc2_rule "$out"; done
# 3s_vs_4z's seed-1 VBC+VDN did not learn the map (no setting wins 8%), so the trade-off is also
# drawn for its seed 3, and for VBC+QMIX seed 1, whose tuned pair talks (README, claim 4).
if [[ " ${combat[*]} " == *" 3s_vs_4z "* ]]; then
  for method_seed in "vbc_vdn 3 _vbc_vdn_seed3" "vbc_qmix 1 _vbc_qmix"; do
    read -r method seed suffix <<< "$method_seed"
    model=$(python eval/runs.py --runs results/runs_sc2_rule 3s_vs_4z "$method" "$seed")/model.pt
    python eval/tradeoff.py --checkpoint "$model" --out "$out/tradeoff_3s_vs_4z$suffix"
  done
fi
