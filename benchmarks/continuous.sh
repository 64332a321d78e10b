#!/usr/bin/env bash
# Every method on the shipped Box-action agents (issue 20): paper, the default (avoid) and
# finetune, three seeds each, on Pendulum (the corpus's left half of the circle) and
# LunarLanderContinuous (the paper's tilt). Pendulum at 200 evaluation episodes per action
# mode, LunarLanderContinuous at 1,000. METHODS and ENVS choose a subset.
#
#   bash benchmarks/continuous.sh       # about 25 min on 2 cores
#
# Writes one sweep folder per env and method under benchmarks/results/continuous/, and table.md there.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/continuous}
METHODS=${METHODS:-"paper ours finetune"}
ENVS=${ENVS:-"pendulum lunarlander_continuous"}
SWEEP="progress=false eval.every=1000 hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=42,43,44"
folders=()
for env in $ENVS; do
  episodes=200
  [ "$env" = lunarlander_continuous ] && episodes=1000
  for method in $METHODS; do
    python -m trl_unlearn -m env=$env method=$method eval.episodes=$episodes $SWEEP \
      hydra.sweep.dir=$OUT/${env}_${method}
    folders+=("$OUT/${env}_${method}")
  done
done
python benchmarks/heldout_table.py --costs "${folders[@]}" > $OUT/table.md
