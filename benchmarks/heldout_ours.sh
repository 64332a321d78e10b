#!/usr/bin/env bash
# Held-out check of the default method (method=ours, which runs method=online) on CartPole agents
# trained after its design was fixed, at seeds no tuning read (200-203).
#
#   bash benchmarks/heldout_ours.sh     # about 50 min on 2 cores (+40 min to train the agents)
#
# The set is, by a fixed rule, each seed's snapshots at 301K, 401K and 501K frames: 12 agents
# from low to high occupancy (make_pool.py; their occupancy in $OUT/pool/seed*.json). Each is
# unlearned at three seeds on the cart region (x[0] > 0) and on the pole region (x[2] > 0.01),
# evaluated on 200 episodes per action mode. Writes the runs' metrics.json as one file of rows,
# $OUT/runs.jsonl (benchmarks/compact_results.py), and table.md from it (python
# benchmarks/heldout_table.py $OUT/runs.jsonl --goals 0.2 0.5 --costs); the run folders stay in
# $OUT/runs/ (not committed).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/heldout_ours}
CACHE=${TRL_UNLEARN_CACHE:-$HOME/.cache/trl_unlearn}
read -r -a SEEDS <<< "${SEEDS:-200 201 202 203}"
missing=()
for seed in "${SEEDS[@]}"; do
  [ -f "$CACHE/pool/CartPole-v1-seed$seed-501k.pt" ] || missing+=("$seed")
done
if [ ${#missing[@]} -gt 0 ]; then
  python benchmarks/make_pool.py --seeds "${missing[@]}" --first 300000 --every 100000 --results $OUT/pool
fi
AGENTS=$(for seed in "${SEEDS[@]}"; do for k in 301k 401k 501k; do printf '%s,' "$CACHE/pool/CartPole-v1-seed$seed-$k.pt"; done; done)
AGENTS=${AGENTS%,}
COMMON=("agent.path=$AGENTS" eval.episodes=200 progress=false hydra/launcher=joblib hydra.launcher.n_jobs=${JOBS:-2})
python -m trl_unlearn -m method=ours seed=42,43,44 "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/cart_right
python -m trl_unlearn -m method=ours seed=42,43,44 "region.expr='x[2] > 0.01'" "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/pole_right
python benchmarks/compact_results.py $OUT --order cart_right pole_right
python benchmarks/heldout_table.py $OUT/runs.jsonl --goals 0.2 0.5 --costs > $OUT/table.md
