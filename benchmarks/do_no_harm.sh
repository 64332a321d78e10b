#!/usr/bin/env bash
# The default method where it was tuned, and the headline command, measured with enough
# episodes to see harm (issue 15): the pool's four moderate-occupancy CartPole agents at
# three seeds (the same agents and seeds as benchmarks/compare_pool.sh), and
# `method=avoid env=lunarlander` (method=ours before 0.3.0) on the shipped agent at 1,000 episodes per action mode.
#
#   bash benchmarks/do_no_harm.sh       # about 25 min on 2 cores
#
# Writes the runs' rows to benchmarks/results/do_no_harm/runs.jsonl (sweeps pool_moderate and
# lunarlander; the run folders stay in runs/ there, not committed) and table.md from them.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/do_no_harm}
POOL=benchmarks/results/pool/agents
SHIPPED=trl_unlearn/pretrained
MODERATE=$SHIPPED/CartPole-v1-seed44-047e372d25a7.pt,$POOL/CartPole-v1-seed52-501k.pt,$POOL/CartPole-v1-seed53-501k.pt,$POOL/CartPole-v1-seed50-450k.pt
python -m trl_unlearn -m method=avoid seed=42,43,44 "agent.path=$MODERATE" eval.episodes=200 eval.every=1000 \
  progress=false hydra/launcher=joblib hydra.launcher.n_jobs=2 hydra.sweep.dir=$OUT/runs/pool_moderate
python -m trl_unlearn method=avoid env=lunarlander eval.episodes=1000 eval.every=1000 progress=false \
  hydra.run.dir=$OUT/runs/lunarlander
python benchmarks/compact_results.py $OUT --order pool_moderate lunarlander
python benchmarks/heldout_table.py $OUT > $OUT/table.md
