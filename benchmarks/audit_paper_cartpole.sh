#!/bin/bash
# The audit of the paper's CartPole methods (issue 8), on the committed sweep.
cd /work/main && . .venv/bin/activate
export TRL_UNLEARN_CACHE=/work/main/cache
R=benchmarks/results/paper_cartpole
for run in $R/[0-9]_* $R/1[01]_*; do  # the stored-data runs and finetune
  python -m trl_unlearn.audit membership $run > /dev/null
  python -m trl_unlearn.audit distance $run --reference $R/12_retrain_seed42 > /dev/null
done
for run in $R/0_ours_seed42 $R/3_no_filter_seed42 $R/6_random_seed42 $R/9_finetune_seed42; do
  python -m trl_unlearn.audit relearn $run --reference $R/12_retrain_seed42 --budget 20480 > /dev/null
done
echo audit done
