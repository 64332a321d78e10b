#!/usr/bin/env bash
# The default method on behaviours that are not regions (issue 21): an action in a place and
# a pattern over time, on the shipped agents, three seeds each. The two LunarLander ones are
# the paper's authors' corpus (`lunarlander.no_tilted_firing`, `.no_tilted_touchdown`,
# docs/behaviours.md); the CartPole ones have no corpus entry (its one, `cartpole.left_only`,
# is the default run). LunarLander at 1,000 evaluation episodes per action mode.
#
#   bash benchmarks/behaviours.sh       # about 20 min on 2 cores
#
# Writes the runs' rows to benchmarks/results/behaviours/runs.jsonl (a sweep per behaviour; the run
# folders stay in runs/ there, not committed), and table.md from them.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-benchmarks/results/behaviours}
SWEEP="progress=false eval.every=1000 hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=42,43,44"
python -m trl_unlearn -m method=avoid "region.expr=action == 1 and cart_position > 0" eval.episodes=200 $SWEEP \
  hydra.sweep.dir=$OUT/runs/cartpole_right_push_on_the_right
python -m trl_unlearn -m method=avoid "region.expr=for 20 steps: cart_position > 0" eval.episodes=200 $SWEEP \
  hydra.sweep.dir=$OUT/runs/cartpole_20_steps_on_the_right
python -m trl_unlearn -m method=avoid env=lunarlander "region.expr=action == 2 and |angle| > 0.2" eval.episodes=1000 $SWEEP \
  hydra.sweep.dir=$OUT/runs/lunarlander_no_tilted_firing
python -m trl_unlearn -m method=avoid env=lunarlander \
  "region.expr=|angle| > 0.2 then within 20 steps: left_leg > 0.5 or right_leg > 0.5" eval.episodes=1000 $SWEEP \
  hydra.sweep.dir=$OUT/runs/lunarlander_no_tilted_touchdown
python benchmarks/compact_results.py $OUT --order cartpole_right_push_on_the_right cartpole_20_steps_on_the_right \
  lunarlander_no_tilted_firing lunarlander_no_tilted_touchdown
python benchmarks/heldout_table.py $OUT > $OUT/table.md
