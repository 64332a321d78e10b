#!/usr/bin/env bash
# The do-no-harm check (issue 15): the default stored-data method on CartPole agents that no
# one tuned on, trained at fresh seeds (100-105) that the tuning never reads.
#
#   bash benchmarks/heldout.sh          # about 45 min on 2 cores (+12 min to train the agents)
#   SEEDS="106 107 108 109" OUT=benchmarks/results/heldout_b bash benchmarks/heldout.sh   # a fresh set
#   METHOD=avoid_offline SEEDS=... OUT=... bash benchmarks/heldout.sh                      # another method
#
# The held-out set is, by a fixed rule, every seed's final agent (501,760 frames) and its
# 301,056-frame snapshot: 12 agents from low (< 0.2) to high (>= 0.9) occupancy
# (benchmarks/results/heldout/seed*.json, from make_pool.py). They are trained into the
# cache, not committed. Each is unlearned with method=$METHOD (avoid, the stored-data method these sets measured as method=ours before 0.3.0) on the
# paper's region (cart right, x[0] > 0) at three seeds and on a second region (pole leaning
# right, x[2] > 0.01) at two (POLE_SEEDS), evaluated on 200 episodes per action mode.
# Writes the runs' rows to $OUT/runs.jsonl (benchmarks/compact_results.py; sweeps cart_right and
# pole_right, the run folders staying in $OUT/runs/, not committed) and table.md from them
# (python benchmarks/heldout_table.py).
set -euo pipefail
cd "$(dirname "$0")/.."
METHOD=${METHOD:-avoid}
if [ "$METHOD" != avoid ] && [ -z "${OUT:-}" ]; then
  echo "heldout.sh: set OUT for METHOD=$METHOD (the default folder holds method=avoid runs)" >&2
  exit 2
fi
OUT=${OUT:-benchmarks/results/heldout}
CACHE=${TRL_UNLEARN_CACHE:-$HOME/.cache/trl_unlearn}
read -r -a SEEDS <<< "${SEEDS:-100 101 102 103 104 105}"
missing=()
for seed in "${SEEDS[@]}"; do
  [ -f "$CACHE/pool/CartPole-v1-seed$seed-501k.pt" ] || missing+=("$seed")
done
if [ ${#missing[@]} -gt 0 ]; then
  python benchmarks/make_pool.py --seeds "${missing[@]}" --first 300000 --every 100000 --results $OUT
fi
AGENTS=$(for seed in "${SEEDS[@]}"; do for k in 301k 501k; do printf '%s,' "$CACHE/pool/CartPole-v1-seed$seed-$k.pt"; done; done)
AGENTS=${AGENTS%,}
COMMON=("agent.path=$AGENTS" eval.episodes=200 eval.every=1000 progress=false hydra/launcher=joblib hydra.launcher.n_jobs=2)
python -m trl_unlearn -m method=$METHOD seed=42,43,44 "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/cart_right
python -m trl_unlearn -m method=$METHOD seed=${POLE_SEEDS:-42,43} "region.expr='x[2] > 0.01'" "${COMMON[@]}" hydra.sweep.dir=$OUT/runs/pole_right
python benchmarks/compact_results.py $OUT --order cart_right pole_right
python benchmarks/heldout_table.py $OUT --only cart_right pole_right > $OUT/table.md
