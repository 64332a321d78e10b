#!/usr/bin/env bash
# The attainable frontier (issue 33): what method=retrain reaches on the goal regions at its full
# budget, beside method=ours on the same agent, so that each goal is set against what is possible.
#
#   bash benchmarks/frontier.sh     # about 75 min on 2 cores, three jobs side by side
#
# CartPole, the shipped agent 44 (the default), the cart region x[0] > 0 and the pole region
# x[2] > 0.01, seeds 42-44, 200 evaluation episodes per mode:
#   retrain_*      the paper's shaping (the region's reward replaced by -1), 500,000 frames;
#   retrain_add_*  the region's reward lowered by 0.5 (still above ending the episode), 500,000 frames;
#   ours_*         the default method.
# LunarLander tilt, the shipped agent 42: retrain at the paper's shaping for the agent's own
# 2,000,000 pre-training frames, seed 42, 1,000 evaluation episodes per mode.
# Writes $OUT/runs.jsonl (the runs' metrics.json, one per line) and $OUT/table.md; the run
# folders stay in $OUT/runs/ (not committed).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/frontier}
RUNS=$OUT/runs
COMMON=(eval.episodes=200 progress=false)
python -m trl_unlearn method=retrain env=lunarlander seed=42 method.env_steps=2000000 eval.episodes=1000 \
  progress=false hydra.run.dir=$RUNS/retrain_lunarlander_tilt/0_retrain_agent42_seed42 &
cartpole() {  # $1: the sweep's prefix, the rest: its method's overrides
  local prefix=$1
  shift
  python -m trl_unlearn -m "$@" seed=42,43,44 "${COMMON[@]}" hydra.sweep.dir=$RUNS/${prefix}_cart_right
  python -m trl_unlearn -m "$@" seed=42,43,44 "region.expr='x[2] > 0.01'" "${COMMON[@]}" \
    hydra.sweep.dir=$RUNS/${prefix}_pole_right
}
(cartpole retrain method=retrain; cartpole ours method=ours) &
cartpole retrain_add method=retrain method.shaping=add method.penalty=-0.5
wait
SWEEPS=(ours_cart_right ours_pole_right retrain_add_cart_right retrain_add_pole_right retrain_cart_right
  retrain_pole_right retrain_lunarlander_tilt)
python benchmarks/heldout_table.py --rows "${SWEEPS[@]/#/$RUNS/}" > $OUT/runs.jsonl
# Each sweep's goal: a fifth of the start's FRF on the cart, half on the pole and the tilt.
python benchmarks/heldout_table.py $OUT/runs.jsonl --goals 0.2 0.5 0.2 0.5 0.2 0.5 0.5 --costs > $OUT/table.md
