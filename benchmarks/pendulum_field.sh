#!/usr/bin/env bash
# The field on Pendulum's left swing (issue 34, item 3): `finetune` and `ppo_lagrangian` at the
# budget `ours` spends there (200,000 env steps), on the agents of heldout_pendulum.sh (42, 46, 47;
# run it first), unlearning seed 42, 200 evaluation episodes per mode; and `retrain` (its full
# 500,000 frames) on the shipped agent, the attainable frontier.
#
#   bash benchmarks/pendulum_field.sh     # about 40 min on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/pendulum_ours}
python -m trl_unlearn -m method=finetune,ppo_lagrangian env=pendulum base_seed=42,46,47 seed=42 \
  method.env_steps=200000 ++method.eval_every_frames=50000 eval.episodes=200 progress=false \
  hydra.sweep.dir=$OUT/runs/field &
python -m trl_unlearn -m method=retrain env=pendulum seed=42 method.eval_every_frames=100000 eval.episodes=200 \
  progress=false hydra.sweep.dir=$OUT/runs/frontier &
wait
python benchmarks/heldout_table.py --rows $OUT/runs/field $OUT/runs/frontier > $OUT/field.jsonl
python benchmarks/heldout_table.py $OUT/field.jsonl --costs > $OUT/field.md
