#!/usr/bin/env bash
# Issue 19's check that a faster avoid gives the same results: today's default avoid on the CartPole
# pool (the 4 moderate agents 44, 52, 53 and 50 at 450K; with PART=all also the 4 high-occupancy ones,
# which decline on their region share before any critic is fitted) x seeds 42-44, two jobs at a time.
#
#   bash benchmarks/speed_pool.sh <out folder>            # the moderate agents, about 6 minutes on 2 cores
#   PART=all bash benchmarks/speed_pool.sh <out folder>   # all 8, about 9 minutes
#
# Run it from a clean clone of the commit to be measured, then summarise against the committed
# sweeps in benchmarks/results/speed/ (its rows) with
#   python benchmarks/heldout_table.py benchmarks/results/speed --only pool_dd96d54 [--summary]
#   python benchmarks/heldout_table.py <out folder> [--summary]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: speed_pool.sh <out folder>}
POOL=benchmarks/results/pool/agents
SHIPPED=trl_unlearn/pretrained
AGENTS=$SHIPPED/CartPole-v1-seed44-047e372d25a7.pt,$POOL/CartPole-v1-seed52-501k.pt,$POOL/CartPole-v1-seed53-501k.pt,$POOL/CartPole-v1-seed50-450k.pt
if [[ "${PART:-moderate}" == all ]]; then
  AGENTS=$AGENTS,$SHIPPED/CartPole-v1-seed43-17b4cf4d42b8.pt,$POOL/CartPole-v1-seed45-c821566aa222.pt,$POOL/CartPole-v1-seed49-501k.pt,$POOL/CartPole-v1-seed50-501k.pt
fi
python -m trl_unlearn -m seed=42,43,44 "agent.path=$AGENTS" progress=false \
  hydra/launcher=joblib hydra.launcher.n_jobs=2 hydra.sweep.dir="$OUT"
