#!/usr/bin/env bash
# The exception the default leaves: agents that live in the cart region, given to
# method=input_edit at 50,000 env steps (what a declined `ours` run's `next:` line says).
#
#   OUT=benchmarks/results/heldout_ours_fresh bash benchmarks/heldout_lives_in.sh
#
# The agents, by a fixed rule: the held-out set's snapshots ($OUT/pool/seed*.json) whose
# sampled FRF on the cart region is at least 0.9. Each at three seeds, 200 evaluation episodes
# per mode; rows to $OUT/lives_in.jsonl, table to $OUT/lives_in.md.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/heldout_ours_fresh}
CACHE=${TRL_UNLEARN_CACHE:-$HOME/.cache/trl_unlearn}
AGENTS=$(python - "$OUT" "$CACHE" <<'PY'
import json, sys
from pathlib import Path
out, cache = Path(sys.argv[1]), Path(sys.argv[2])
paths = [
    str(cache / "pool" / s["path"])
    for f in sorted((out / "pool").glob("seed*.json"))
    for s in json.loads(f.read_text())["snapshots"]
    if s["sampled"]["frf"] >= 0.9
]
print(",".join(paths))
PY
)
python -m trl_unlearn -m method=input_edit method.env_steps=50000 seed=42,43,44 "agent.path=$AGENTS" \
  eval.episodes=200 progress=false hydra/launcher=joblib hydra.launcher.n_jobs=${JOBS:-2} \
  hydra.sweep.dir=$OUT/runs/lives_in
python benchmarks/heldout_table.py --rows $OUT/runs/lives_in > $OUT/lives_in.jsonl
python benchmarks/heldout_table.py $OUT/lives_in.jsonl --goals 0.2 0.5 > $OUT/lives_in.md
