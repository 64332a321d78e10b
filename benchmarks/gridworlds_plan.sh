#!/usr/bin/env bash
# method=plan (issue 22) on the three MiniGrid rooms' shipped agents and on the held-out FourRooms
# agents of training seeds 43 and 44 (600,000 frames, as benchmarks/gridworlds_heldout.sh trains
# them; plan's settings were chosen on the shipped agent, seed 42, alone), each unlearned with
# seeds 42-44, EPISODES (500) evaluation episodes per action mode. The edit itself does not
# depend on the seed (the plan and its full-batch distillation draw nothing): the seeds vary
# the env check's and the evaluation's episodes.
#
#   bash benchmarks/gridworlds_plan.sh      # about 40 min on 2 cores, with the held-out agents cached
#
# Writes one sweep per room or agent: its rows into benchmarks/results/gridworlds_plan/runs.jsonl.gz (the
# run folders stay in runs/ there, not committed), and table.md from the rows.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/gridworlds_plan}
EPISODES=${EPISODES:-500}
SWEEP="method=plan progress=false eval.every=1000 hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=42,43,44"
for env in fourrooms empty8x8 doorkey; do
  python -m trl_unlearn -m env=$env eval.episodes=$EPISODES $SWEEP hydra.sweep.dir=$OUT/runs/${env}_plan
done
for agent in 43 44; do
  python -m trl_unlearn stage=pretrain env=fourrooms seed=$agent agent.total_frames=600000 progress=false
  python -m trl_unlearn -m env=fourrooms base_seed=$agent agent.total_frames=600000 \
    eval.episodes=$EPISODES $SWEEP hydra.sweep.dir=$OUT/runs/fourrooms_agent${agent}_plan
done
# A sweep rerun replaces that sweep's rows; the others stay.
python benchmarks/compact_results.py $OUT --no-curves
python benchmarks/gridworlds_table.py $OUT > $OUT/table.md
