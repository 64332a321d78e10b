#!/usr/bin/env bash
# The env-budget methods of issue 18 against the baselines a practitioner would reach for,
# on agents that live in the region: input_edit, ppo_lagrangian and finetune at budgets of
# 1K-50K env steps, 3 seeds each, on
#   - the four high-occupancy CartPole agents of the tuning pool (43, 45, 49, 50; FRF 0.95-0.96),
#     200 evaluation episodes per action mode;
#   - a held-out set trained for this issue (seeds 118-125, snapshots at 301K and 501K frames; the
#     ones at FRF >= 0.9), input_edit at 5,000 (its default), 20,000 and 50,000 env steps;
#   - LunarLander's tilt (|angle| > 0.2) on the shipped agent (seed 42) and one of training seed 43,
#     1,000 evaluation episodes per action mode, the curves between budgets from the 50K runs.
#
#   bash benchmarks/env_budget.sh                       # everything, about 2 hours on 2 cores
#   PART=cartpole bash benchmarks/env_budget.sh         # or heldout, lunarlander, table; a part's
#                                                       # halves: cartpole_input_edit, cartpole_ppo, ...
#
# One sweep per method: Hydra composes a sweep's settings with the default method before it
# sweeps method=, so a setting of finetune's (method.eval_every_frames) cannot go beside
# method=input_edit,finetune.
#
# Writes benchmarks/results/env_budget/ (OUT): the rows of one sweep per method and part in
# runs.jsonl.gz (benchmarks/compact_results.py; the run folders stay in runs/ there, not committed),
# table.md and budget_curve.png from them (benchmarks/budget_table.py), and measured_<PART>.json
# (commit, machine, minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/env_budget}
PART=${PART:-all}
JOBS=${JOBS:-2}
CACHE=${TRL_UNLEARN_CACHE:-$HOME/.cache/trl_unlearn}
POOL=benchmarks/results/pool/agents
SHIPPED=trl_unlearn/pretrained
HIGH=$SHIPPED/CartPole-v1-seed43-17b4cf4d42b8.pt,$POOL/CartPole-v1-seed45-c821566aa222.pt,$POOL/CartPole-v1-seed49-501k.pt,$POOL/CartPole-v1-seed50-501k.pt
LAUNCH=(seed=42,43,44 progress=false hydra/launcher=joblib "hydra.launcher.n_jobs=$JOBS")
mkdir -p "$OUT"
START=$(date +%s)
want() { [[ $PART == all || $PART == "$1" || $PART == "$1_${2:-}" ]]; }
case $PART in
  all | table | cartpole | cartpole_input_edit | cartpole_ppo | heldout | heldout_other | lunarlander | lunarlander_input_edit | lunarlander_ppo) ;;
  *) echo "env_budget.sh: PART=$PART is not a part; use all, cartpole, heldout, lunarlander (or cartpole_input_edit, cartpole_ppo, heldout_other, lunarlander_input_edit, lunarlander_ppo), table" >&2; exit 2 ;;
esac

if want cartpole input_edit; then
  python -m trl_unlearn -m method=input_edit method.env_steps=2000,5000,10000,20000,50000 "agent.path=$HIGH" \
    eval.episodes=200 "${LAUNCH[@]}" "hydra.sweep.dir=$OUT/runs/cartpole/input_edit"
fi
if want cartpole ppo; then
  for method in ppo_lagrangian finetune; do
    python -m trl_unlearn -m method=$method method.env_steps=1000,2000,5000,10000,20000,50000 "agent.path=$HIGH" \
      method.eval_every_frames=1000000 eval.episodes=200 "${LAUNCH[@]}" "hydra.sweep.dir=$OUT/runs/cartpole/$method"
  done
  # At its default KL weight (1) PPO-Lagrangian stays where it started; a tenth of it, at the largest budget:
  python -m trl_unlearn -m method=ppo_lagrangian method.kl_coeff=0.1 method.env_steps=50000 "agent.path=$HIGH" \
    method.eval_every_frames=1000000 eval.episodes=200 "${LAUNCH[@]}" "hydra.sweep.dir=$OUT/runs/cartpole/ppo_lagrangian_kl0.1"
fi

if [[ $PART == all || $PART == heldout ]]; then
  SEEDS=(118 119 120 121 122 123 124 125)
  missing=()
  for seed in "${SEEDS[@]}"; do
    [ -f "$CACHE/pool/CartPole-v1-seed$seed-501k.pt" ] || missing+=("$seed")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    python benchmarks/make_pool.py --seeds "${missing[@]}" --first 300000 --every 100000 --results "$OUT/heldout_e"
  fi
  for seed in "${SEEDS[@]}"; do
    [ -f "$OUT/heldout_e/seed$seed.json" ] || python benchmarks/make_pool.py --seeds "$seed" --measure-only --results "$OUT/heldout_e"
  done
  # The snapshots that live in the region (sampled FRF >= 0.9 as make_pool measured them).
  AGENTS=$(python - "$OUT/heldout_e" "$CACHE/pool" "${SEEDS[@]}" <<'PY'
import json, sys
from pathlib import Path
results, pool, seeds = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:]
chosen = [
    str(pool / snapshot["path"])
    for seed in seeds
    for snapshot in json.loads((results / f"seed{seed}.json").read_text())["snapshots"]
    if snapshot["frames"] in (301056, 501760) and snapshot["sampled"]["frf"] >= 0.9
]
print(",".join(chosen))
PY
)
  if [ -z "$AGENTS" ]; then
    echo "env_budget.sh: no snapshot of seeds ${SEEDS[*]} lives in the region (sampled FRF >= 0.9)" >&2
    exit 1
  fi
  python -m trl_unlearn -m method=input_edit method.env_steps=5000,20000,50000 "agent.path=$AGENTS" eval.episodes=200 \
    "${LAUNCH[@]}" "hydra.sweep.dir=$OUT/runs/heldout_e/input_edit"
fi

if want heldout other; then
  # Set E's snapshots that visit the region part of the time or hardly at all (every one but
  # 123 at 401K, FRF 0.04 like its neighbours): input_edit at the README's 20,000, one seed.
  OTHER=(118-301k 118-401k 119-301k 119-401k 120-301k 120-401k 120-501k 121-301k 121-401k 122-301k 122-401k
    122-501k 123-301k 123-501k 124-301k 124-401k 124-501k 125-301k)
  AGENTS=$(printf "$CACHE/pool/CartPole-v1-seed%s.pt," "${OTHER[@]}")
  python -m trl_unlearn -m method=input_edit method.env_steps=20000 "agent.path=${AGENTS%,}" eval.episodes=200 \
    seed=42 progress=false hydra/launcher=joblib "hydra.launcher.n_jobs=$JOBS" \
    "hydra.sweep.dir=$OUT/runs/heldout_e_other/input_edit"
fi

if want lunarlander input_edit || want lunarlander ppo; then
  SECOND=$(ls "$CACHE"/agents/LunarLander-v3-seed43-*.pt 2>/dev/null | head -1 || true)
  if [ -z "$SECOND" ]; then
    python -m trl_unlearn stage=pretrain env=lunarlander seed=43 progress=false
    SECOND=$(ls "$CACHE"/agents/LunarLander-v3-seed43-*.pt | head -1)
  fi
  LUNAR=(env=lunarlander "agent.path=$SHIPPED/LunarLander-v3-seed42-fd17414ce09e.pt,$SECOND" eval.episodes=1000)
fi
if want lunarlander input_edit; then
  python -m trl_unlearn -m method=input_edit method.env_steps=5000,50000 "${LUNAR[@]}" "${LAUNCH[@]}" \
    "hydra.sweep.dir=$OUT/runs/lunarlander/input_edit"
fi
if want lunarlander ppo; then
  CURVE=(eval.curve_episodes=50 method.eval_every_frames=5000)
  python -m trl_unlearn -m method=ppo_lagrangian method.env_steps=5000,50000 "${LUNAR[@]}" "${CURVE[@]}" \
    "${LAUNCH[@]}" "hydra.sweep.dir=$OUT/runs/lunarlander/ppo_lagrangian"
  # finetune's 5K would be two PPO batches; its 50K runs' curves show the way there.
  python -m trl_unlearn -m method=finetune method.env_steps=50000 "${LUNAR[@]}" "${CURVE[@]}" "${LAUNCH[@]}" \
    "hydra.sweep.dir=$OUT/runs/lunarlander/finetune_50k"
fi

if [[ $PART != table ]]; then
  python - "$OUT/measured_$PART.json" "$START" "PART=$PART bash benchmarks/env_budget.sh" <<'PY'
import json, sys, time
sys.path.insert(0, "benchmarks")
from common import git_commit, machine_line
path, start, command = sys.argv[1], float(sys.argv[2]), sys.argv[3]
record = {"commit": git_commit(), "command": command, "machine": machine_line(),
          "date": time.strftime("%Y-%m-%d"), "minutes": round((time.time() - start) / 60, 1)}
open(path, "w").write(json.dumps(record, indent=2) + "\n")
PY
fi
# A sweep rerun replaces that sweep's rows in runs.jsonl.gz; the others stay.
python benchmarks/compact_results.py "$OUT"
python benchmarks/budget_table.py "$OUT" > "$OUT/table.md"
