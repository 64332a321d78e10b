#!/usr/bin/env bash
# The FourRooms preset (method=avoid_fourrooms: avoid without its action-skill gate) on agents
# it was not set on (issue 22): FourRooms agents of training seeds 43 and 44 at 600,000 frames,
# trained after the preset was fixed on the shipped agent (seed 42), each unlearned with
# seeds 42-44 by the default command (`method=ours`, which runs the preset on env=fourrooms),
# 500 evaluation episodes per action mode.
#
#   bash benchmarks/gridworlds_heldout.sh      # about 40 min on 2 cores, 14 of them training
#
# Writes benchmarks/results/gridworlds_heldout/runs.jsonl.gz (a sweep per agent; the run folders stay in
# runs/ there, not committed) and table.md from it.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/gridworlds_heldout}
SEEDS=${SEEDS:-"43 44"}
SWEEP="progress=false eval.every=1000 hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=42,43,44"
for agent in $SEEDS; do
  python -m trl_unlearn stage=pretrain env=fourrooms seed=$agent agent.total_frames=600000 progress=false
  python -m trl_unlearn -m env=fourrooms method=ours base_seed=$agent agent.total_frames=600000 \
    eval.episodes=500 $SWEEP hydra.sweep.dir=$OUT/runs/fourrooms_agent$agent
done
# A sweep rerun replaces that sweep's rows; the others stay.
python benchmarks/compact_results.py $OUT --no-curves
python benchmarks/gridworlds_table.py $OUT > $OUT/table.md
