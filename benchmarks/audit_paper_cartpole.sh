#!/bin/bash
# The audit of the paper's CartPole methods: run after
#   python -m trl_unlearn -m experiment=paper_cartpole hydra.sweep.dir=benchmarks/results/paper_cartpole
# Membership inference and distance to the never-learned agent (retrain, seed 42) for
# every stored-data and fine-tuning run; the relearning attack (20,480 frames at most)
# for seed 42 of each. Results land in each run's audit.json and in the report.
set -euo pipefail
cd "$(dirname "$0")/.."
R=benchmarks/results/paper_cartpole
REFERENCE=$R/12_retrain_seed42
for run in $R/[0-9]_* $R/1[01]_*; do
  python -m trl_unlearn.check.audit membership "$run" > /dev/null
  python -m trl_unlearn.check.audit distance "$run" --reference "$REFERENCE" > /dev/null
done
# Job folders are named by the preset (0_paper_seed42); the committed rows of 1fb3ba2 and before by the
# registry name (0_ours_seed42).
for run in $R/0_paper_seed42 $R/3_paper_no_filter_seed42 $R/6_paper_random_seed42 $R/9_finetune_seed42; do
  python -m trl_unlearn.check.audit relearn "$run" --reference "$REFERENCE" --budget 20480 > /dev/null
done
python -m trl_unlearn.report "$R"
