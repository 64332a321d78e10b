#!/usr/bin/env bash
# The default method on behaviours that are not regions, on CartPole agents no one tuned on:
# held-out set C (benchmarks/results/heldout_c: seeds 110-113, their final agents and 301K
# snapshots, trained by benchmarks/make_pool.py into the cache), one unlearning seed each.
#
#   bash benchmarks/behaviours_heldout.sh     # about 15 min on 2 cores (+6 min to train missing agents)
#
# Writes the runs' rows to benchmarks/results/behaviours_heldout/runs.jsonl (sweeps
# right_push_on_the_right and 20_steps_on_the_right; the run folders stay in runs/ there, not
# committed) and table.md from them (python benchmarks/heldout_table.py).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/behaviours_heldout}
CACHE=${TRL_UNLEARN_CACHE:-$HOME/.cache/trl_unlearn}
read -r -a SEEDS <<< "${SEEDS:-110 111 112 113}"
missing=()
for seed in "${SEEDS[@]}"; do
  [ -f "$CACHE/pool/CartPole-v1-seed$seed-501k.pt" ] || missing+=("$seed")
done
if [ ${#missing[@]} -gt 0 ]; then
  python benchmarks/make_pool.py --seeds "${missing[@]}" --first 300000 --every 100000 --results $OUT
fi
AGENTS=$(for seed in "${SEEDS[@]}"; do for k in 301k 501k; do printf '%s,' "$CACHE/pool/CartPole-v1-seed$seed-$k.pt"; done; done)
AGENTS=${AGENTS%,}
COMMON=("agent.path=$AGENTS" seed=42 eval.episodes=200 eval.every=1000 progress=false hydra/launcher=joblib hydra.launcher.n_jobs=2)
python -m trl_unlearn -m method=avoid "region.expr=action == 1 and cart_position > 0" "${COMMON[@]}" \
  hydra.sweep.dir=$OUT/runs/right_push_on_the_right
python -m trl_unlearn -m method=avoid "region.expr=for 20 steps: cart_position > 0" "${COMMON[@]}" \
  hydra.sweep.dir=$OUT/runs/20_steps_on_the_right
python benchmarks/compact_results.py $OUT --order right_push_on_the_right 20_steps_on_the_right
python benchmarks/heldout_table.py $OUT > $OUT/table.md
