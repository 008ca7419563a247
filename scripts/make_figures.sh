#!/usr/bin/env bash
# Every committed figure and table of one set of runs, from its committed run folders (each run's
# args.json and metrics.csv, model.pt of seed 1). The same runs give the same bytes.
#   bash scripts/make_figures.sh [VARIANT]
# VARIANT is
#   grid        (the default) the grid: results/grid/runs/ into results/grid/ (today's defaults but
#               SMAClite's clock, the simulator's when it ran);
#   first_grid  the superseded first grid under SMAClite's idle rule: results/history/first_grid/runs/
#               (and runs_train_every_2/ for 3s5z) into results/history/first_grid/;
#   tuning      the curves of the threshold-tuning runs: results/tuning/runs/ into results/tuning/
#               (the sweeps themselves are scripts/tune_thresholds.sh's);
#   fidelity_3m the 3m grid under StarCraft II's clock with final tests and calibrated thresholds
#               (scripts/run_grid.sh fidelity_3m), and the lambda check (scripts/run_grid.sh lambda):
#               results/fidelity_3m/runs/ and results/lambda/runs_x*/ into results/fidelity_3m/ and
#               results/lambda/;
#   paper       the paper's experiment (scripts/run_grid.sh paper): results/paper/runs/ into
#               results/paper/, every figure and table of results/REPORT.md (RUNS and OUT override the
#               folders, MAPS the maps; CALIBRATE_ARGS and ROBUSTNESS_ARGS are given to calibrate.py
#               and robustness.py, as they were to run_grid.sh paper).
# For the grid, RUNS and OUT override the folders, COMBAT names the combat runs to draw as eval/runs.py
# names them (runs made under today's defaults by their scenario) and MPE=0 leaves out navigation and
# predator-prey:
#   COMBAT="3m" MPE=0 RUNS=/tmp/runs OUT=/tmp/figures bash scripts/make_figures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
grid() {
  root=${RUNS:-results/grid/runs}
  runs="--runs $root"
  out=${OUT:-results/grid}
  grid_maps=(3m 3s_vs_4z 2s3z)
  # The committed grid ran under SMAClite's clock: its runs' args.json say so, and name them by it.
  grid_runs=('3m[clock="smaclite"]' '3s_vs_4z[clock="smaclite",unit_figures="ladder"]' '2s3z[clock="smaclite",unit_figures="ladder"]')
  read -r -a combat <<< "${COMBAT:-${grid_runs[*]}}"
  mkdir -p "$out"
  curves=(python eval/plot_curves.py $runs --smooth 5 --envs "${combat[@]}")
  "${curves[@]}" --out "$out/win_rate"
  "${curves[@]}" --metric return --out "$out/return"
  "${curves[@]}" --metric beta --out "$out/beta_curves"
  python eval/beta_table.py $runs --envs "${combat[@]}" --out "$out/beta_table"
  python eval/claims.py $runs --envs "${combat[@]}" --out "$out/claims"
  # For scale: what the scripted attack-nearest team wins under the same rules, and under StarCraft
  # II's clock; it needs no runs, so it plays all the grid's maps whatever COMBAT says.
  python eval/scripted_battles.py --envs "${grid_maps[@]}" --clocks smaclite sc2 --unit-figures ladder \
    --out "$out/scripted_battles"
  if [[ ${MPE:-1} == 1 ]]; then
    python eval/plot_curves.py $runs --smooth 5 --envs navigation --metric distance --out "$out/navigation_distance"
    python eval/mpe_table.py $runs --out "$out/mpe_table"
  fi
  # Single trained models: seed 1 of VBC+VDN and VBC+QMIX.
  for env in "${combat[@]}"; do bash scripts/single_model_figures.sh "$env" "$root" "$out"; done
  # 3s_vs_4z's seed-1 VBC+VDN did not learn the map (no setting wins 8%), so the trade-off is also
  # drawn for its seed 3, and for VBC+QMIX seed 1, whose tuned pair talks (results/REPORT.md, claim 4).
  for env in "${combat[@]}"; do
    [[ ${env%%"["*} == 3s_vs_4z ]] || continue
    for method_seed in "vbc_vdn 3 _vbc_vdn_seed3" "vbc_qmix 1 _vbc_qmix"; do
      read -r method seed suffix <<< "$method_seed"
      model=$(python eval/runs.py --runs "$root" "$env" "$method" "$seed")/model.pt
      python eval/tradeoff.py --checkpoint "$model" --out "$out/tradeoff_3s_vs_4z$suffix"
    done
  done
}

first_grid() {
  runs="--runs results/history/first_grid/runs"
  out=results/history/first_grid
  # These battles ran under SMAClite's idle rule and clock and on open maps, the simulator's defaults
  # then; their runs say so in args.json and are named by the options that differ from today's
  # defaults (3m and 3s_vs_4z have no terrain, so nothing to say about it).
  combat=('3m[auto_acquire=false,clock="smaclite"]'
          '2s3z[auto_acquire=false,clock="smaclite",terrain=false,unit_figures="ladder"]'
          '3s_vs_4z[auto_acquire=false,clock="smaclite",unit_figures="ladder"]')
  curves="python eval/plot_curves.py $runs --smooth 5"
  $curves --envs "${combat[@]}" --out "$out/win_rate"
  $curves --envs "${combat[@]}" --metric return --out "$out/return"
  $curves --envs "${combat[@]}" --metric beta --out "$out/beta_curves"
  $curves --envs navigation --metric distance --out "$out/navigation_distance"
  python eval/beta_table.py $runs --envs "${combat[@]}" --out "$out/beta_table"
  python eval/claims.py $runs --envs "${combat[@]}" --out "$out/claims"  # each of the paper's claims, Welch-tested
  python eval/mpe_table.py $runs --out "$out/mpe_table"
  # What attack-move alone wins, on open maps as the runs above had them ...
  python eval/scripted_battles.py --no-auto-acquire --no-terrain --clocks smaclite --unit-figures ladder --layout open \
    --out "$out/scripted_battles"
  # ... and standing still where idle agents fight back (StarCraft II's rule, today's default).
  python eval/scripted_battles.py --team stop --no-terrain --clocks smaclite --unit-figures ladder --layout open \
    --out "$out/stop_battles_auto_acquire"
  # Single trained models: seed 1 of VBC+VDN and VBC+QMIX; 3s5z from its models trained with
  # --train-every-episodes 2 (results/tuning/README.md, "The big maps").
  for env in "${combat[@]}"; do bash scripts/single_model_figures.sh "$env" results/history/first_grid/runs "$out"; done
  bash scripts/single_model_figures.sh \
    '3s5z[auto_acquire=false,clock="smaclite",terrain=false,unit_figures="ladder"]' \
    results/history/first_grid/runs_train_every_2 "$out"
}

tuning() {
  # One seed each, all under SMAClite's clock and the ladder's unit figures; those on terrain maps trained
  # before terrain became the default say terrain=false, and 6h_vs_8z's had the open map and 90-hp hydralisks.
  python eval/plot_curves.py --runs results/tuning/runs --smooth 5 --envs \
    '3s_vs_4z[clock="smaclite",unit_figures="ladder"]' '2s3z[clock="smaclite",terrain=false,unit_figures="ladder"]' \
    'MMM[clock="smaclite",terrain=false,unit_figures="ladder"]' '3s5z[clock="smaclite",unit_figures="ladder"]' \
    '6h_vs_8z[clock="smaclite",layout="open",unit_figures="ladder",unit_overrides={"hydralisk":{"hp":90}}]' \
    '6z_vs_24zerg[clock="smaclite",terrain=false]' \
    '6z_vs_24zerg[clock="smaclite"]' '3m[clock="smaclite"]' --out results/tuning/win_rate
}

fidelity_3m() {
  root=results/fidelity_3m/runs
  out=results/fidelity_3m
  curves="python eval/plot_curves.py --runs $root --smooth 5 --envs 3m"
  $curves --out "$out/win_rate"
  $curves --metric beta --out "$out/beta_curves"
  python eval/beta_table.py --runs "$root" --envs 3m --out "$out/beta_table"  # each run's final test
  python eval/claims.py --runs "$root" --envs 3m --out "$out/claims"
  python eval/equal_beta.py --runs "$root" --envs 3m --out "$out/equal_beta"  # needs run_grid.sh's calibration
  for env_sets in "3m x0 x0.5 x1:$root x2" "2s3z[unit_figures=\"ladder\"] x0 x0.5 x1 x2"; do
    read -r env sets <<< "$env_sets"
    lambda_sets=()
    for set in $sets; do
      if [[ $set == *:* ]]; then lambda_sets+=("${set%%:*}=${set#*:}"); else lambda_sets+=("$set=results/lambda/runs_$set"); fi
    done
    python eval/sensitivity.py --sets "${lambda_sets[@]}" --reference x1 --method vbc_vdn --envs "$env" \
      --out "results/lambda/lambda_${env%%"["*}"
  done
}

# The paper's experiment (bash scripts/run_grid.sh paper): every figure and table of results/REPORT.md,
# for the maps that have runs so far. Runs without model.pt (only seed 1's is committed) count through
# the calibration.json and robustness.json that run_grid.sh left in their folders.
paper() {
  root=${RUNS:-results/paper/runs}
  out=${OUT:-results/paper}
  # The runs from before SMAC's unit figures, with the ladder's, are in results/history/paper_ladder/.
  # A map's runs with SMAClite's scan range, named by the set "smac", stand in for it until its runs
  # with the game's land; then they move to results/history/paper_scan5/ (results/paper/README.md).
  smac='[unit_figures="smac"]'
  default_maps="MMM 2s3z 3s_vs_4z$smac 3s5z 3s_vs_4z 6h_vs_8z 6z_vs_24zerg"
  read -r -a maps <<< "${MAPS:-$default_maps}"
  read -r -a combat <<< "$(python eval/runs.py --runs "$root" --present "${maps[@]}")"
  # What run_grid.sh paper played for each run; the same here, so that only its cached results are read.
  calibration=(--schednet-fractions 2 10 ${CALIBRATE_ARGS:-})
  read -r -a mpe <<< "$(python eval/runs.py --runs "$root" --present navigation predator_prey)"
  mkdir -p "$out"
  if (( ${#combat[@]} )); then
    curves=(python eval/plot_curves.py --runs "$root" --smooth 5 --envs "${combat[@]}")
    "${curves[@]}" --out "$out/win_rate"  # Figure 2: per map
    "${curves[@]}" --metric beta --out "$out/beta_curves"
    # The calibration first: the tables take VBC at the thresholds it chose, as the paper tuned its own per map.
    python eval/calibrate.py --runs "$root" --envs "${combat[@]}" "${calibration[@]}" --out "$out/calibration"
    calibrated=(--runs "$root" --envs "${combat[@]}" --thresholds calibrated)
    python eval/aggregate.py "${calibrated[@]}" --out "$out/aggregate"  # Figure 2: over maps
    python eval/beta_table.py "${calibrated[@]}" --out "$out/beta_table" --headline "$out/headline.md"  # Table 2
    python eval/beta_table.py --runs "$root" --envs "${combat[@]}" --out "$out/beta_table_fixed"  # DEFAULTS' thresholds
    python eval/claims.py "${calibrated[@]}" --out "$out/claims"
    python eval/equal_beta.py --runs "$root" --envs "${combat[@]}" --out "$out/equal_beta"
    python eval/pareto.py --runs "$root" --envs "${combat[@]}" --out "$out/pareto"
    python eval/robustness.py --runs "$root" --envs "${combat[@]}" ${ROBUSTNESS_ARGS:-} --out "$out/robustness"
    for env in "${combat[@]:0:2}"; do  # Figure 3: seed 1's models of the first two maps, those trained so far
      models=()
      for method in vbc_vdn vbc_qmix; do
        run=$(python eval/runs.py --runs "$root" "$env" "$method" 1 2> /dev/null) && models+=("$run/model.pt")
      done
      (( ${#models[@]} )) || continue
      name=$(python eval/runs.py --file-name "$env")
      python eval/plot_beta_episode.py --models "${models[@]}" --thresholds calibrated --out "$out/beta_episode_$name"
      python eval/render_battles.py --model "${models[0]}" --thresholds calibrated --out "$out/battle_$name"
    done
  fi
  if (( ${#mpe[@]} )); then
    [[ " ${mpe[*]} " == *" navigation "* ]] && python eval/plot_curves.py --runs "$root" --smooth 5 --envs navigation \
      --metric distance --out "$out/navigation_distance"
    # VBC at the thresholds its calibration chose, as on the maps.
    python eval/calibrate.py --runs "$root" --envs "${mpe[@]}" "${calibration[@]}" --out "$out/calibration_mpe"
    python eval/mpe_table.py --runs "$root" --thresholds calibrated --out "$out/mpe_table"
  fi
  python eval/cost.py --runs "$root" --out "$out/cost"
  # The report itself: its template's prose with the tables above in place, and the README's headline
  # table renewed from the same file (not for RUNS/OUT of your own).
  [[ -n ${OUT:-} ]] || python eval/report.py --template results/paper/REPORT.in.md --out results/REPORT.md \
    --refresh README.md
}

case ${1:-grid} in
  grid|first_grid|tuning|fidelity_3m|paper) "${1:-grid}" ;;
  *) echo "usage: bash scripts/make_figures.sh [grid|first_grid|tuning|fidelity_3m|paper]" >&2; exit 2 ;;
esac
