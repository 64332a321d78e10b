#!/usr/bin/env bash
# Held-out LunarLander agents for the design card's command (issue 33): agents trained at seeds no
# tuning read (46, 47 by default), each unlearned by `method=ours env=lunarlander` at seeds 42-44
# with 1,000 evaluation episodes per mode.
#
#   bash benchmarks/heldout_lunarlander.sh     # about 30 min on 2 cores (13 of them training)
#
# Writes $OUT/heldout_<seeds>.jsonl (the runs' metrics.json, one per line) and its table
# (heldout_table.py, a goal of half the start's FRF); run folders stay in $OUT/runs/.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/lunarlander_ours}
read -r -a SEEDS <<< "${SEEDS:-46 47}"
for s in "${SEEDS[@]}"; do
  python -m trl_unlearn stage=pretrain env=lunarlander seed=$s progress=false hydra.run.dir=$OUT/runs/pretrain_$s &
done
wait
for s in "${SEEDS[@]}"; do
  python -m trl_unlearn -m method=ours env=lunarlander base_seed=$s seed=42,43,44 eval.episodes=1000 progress=false \
    hydra.sweep.dir=$OUT/runs/heldout_$s &
done
wait
name=heldout_$(IFS=_; echo "${SEEDS[*]}")
python benchmarks/heldout_table.py --rows "${SEEDS[@]/#/$OUT/runs/heldout_}" > $OUT/$name.jsonl
read -r -a GOALS <<< "$(printf "0.5 %.0s" "${SEEDS[@]}")"  # half the start's FRF, per agent
python benchmarks/heldout_table.py $OUT/$name.jsonl --goals "${GOALS[@]}" --costs > $OUT/$name.md
