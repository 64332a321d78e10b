#!/usr/bin/env bash
# Pendulum's left swing by `method=ours env=pendulum` (issue 34): the shipped agent (42) and agents
# trained at seeds no tuning read (46, 47 by default), each at unlearning seeds 42-44 with 200
# evaluation episodes per mode.
#
#   bash benchmarks/heldout_pendulum.sh     # about 15 min on 2 cores (5 of them training)
#
# Writes $OUT/heldout_<seeds>.jsonl (the runs' metrics.json, one per line) and its table
# (heldout_table.py, a goal of half the start's FRF); run folders stay in $OUT/runs/.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/pendulum_ours}
read -r -a SEEDS <<< "${SEEDS:-46 47}"
for s in "${SEEDS[@]}"; do
  python -m trl_unlearn stage=pretrain env=pendulum seed=$s progress=false hydra.run.dir=$OUT/runs/pretrain_$s &
done
wait
for s in 42 "${SEEDS[@]}"; do
  python -m trl_unlearn -m method=ours env=pendulum base_seed=$s seed=42,43,44 eval.episodes=200 progress=false \
    hydra.sweep.dir=$OUT/runs/heldout_$s
done
name=heldout_$(IFS=_; echo "${SEEDS[*]}")
rows=(42 "${SEEDS[@]}")
python benchmarks/heldout_table.py --rows "${rows[@]/#/$OUT/runs/heldout_}" > $OUT/$name.jsonl
read -r -a GOALS <<< "$(printf "0.5 %.0s" "${rows[@]}")"  # half the start's FRF, per agent
python benchmarks/heldout_table.py $OUT/$name.jsonl --goals "${GOALS[@]}" --costs > $OUT/$name.md
