#!/usr/bin/env bash
# Every method on the Box-action agents (issue 20): paper, the default (avoid) and finetune,
# three seeds each, on Pendulum (the corpus's left half of the circle), LunarLanderContinuous
# (the paper's tilt) and, with the mujoco extra, Walker2d (the corpus's forward fall), Hopper
# and HalfCheetah. Evaluation episodes per action mode: Pendulum 200, LunarLanderContinuous
# 1,000, the MuJoCo envs 50 (episodes of up to 1,000 steps). METHODS and ENVS choose a subset;
# the table covers every folder under OUT.
#
#   bash benchmarks/continuous.sh                                  # Pendulum, LunarLanderContinuous: about 40 min on 2 cores
#   ENVS="walker2d hopper halfcheetah" bash benchmarks/continuous.sh   # each trains its agent first (about 13 min)
#
# Writes one sweep per env and method: its rows into benchmarks/results/continuous/runs.jsonl.gz (the
# run folders stay in runs/ there, not committed), and table.md from the rows.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/continuous}
METHODS=${METHODS:-"paper avoid finetune"}
ENVS=${ENVS:-"pendulum lunarlander_continuous"}
SWEEP="progress=false eval.every=1000 hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=42,43,44"
for env in $ENVS; do
  case $env in
    pendulum) episodes=200 ;;
    lunarlander_continuous) episodes=1000 ;;
    *) episodes=50 ;;
  esac
  for method in $METHODS; do
    python -m trl_unlearn -m env=$env method=$method eval.episodes=$episodes $SWEEP \
      hydra.sweep.dir=$OUT/runs/${env}_${method}
  done
done
# A sweep rerun replaces that sweep's rows; the others stay.
python benchmarks/compact_results.py $OUT
python benchmarks/heldout_table.py --costs $OUT > $OUT/table.md
