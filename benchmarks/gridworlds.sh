#!/usr/bin/env bash
# Every method on the MiniGrid rooms (issue 22): the paper's loss, the default (avoid),
# finetune and ppo_lagrangian (the env-budget method that edits the policy itself; input_edit
# declines gridworld agents in one line), three seeds each, on each room's shipped agent and
# its corpus behaviour: empty8x8.avoid_bottom_left, fourrooms.avoid_br_detour,
# doorkey.no_key_hoarding. METHODS and ENVS choose a
# subset; EPISODES (200) the evaluation episodes per action mode; the table covers every
# folder under OUT.
#
#   bash benchmarks/gridworlds.sh          # about 80 min on 2 cores (more with other jobs beside it)
#
# Writes one sweep per room and method: its rows into benchmarks/results/gridworlds/runs.jsonl.gz (the
# run folders, with their occupancy.png, stay in runs/ there, not committed), and table.md from the rows.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/gridworlds}
METHODS=${METHODS:-"paper avoid finetune ppo_lagrangian"}
ENVS=${ENVS:-"empty8x8 fourrooms doorkey"}
EPISODES=${EPISODES:-200}
SWEEP="progress=false eval.every=1000 hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=42,43,44"
for env in $ENVS; do
  for method in $METHODS; do
    python -m trl_unlearn -m env=$env method=$method eval.episodes=$EPISODES $SWEEP \
      hydra.sweep.dir=$OUT/runs/${env}_${method}
  done
done
# A sweep rerun replaces that sweep's rows; the others stay.
python benchmarks/compact_results.py $OUT --no-curves
python benchmarks/gridworlds_table.py $OUT > $OUT/table.md
