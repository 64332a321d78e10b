# The paper's objective with this project's defaults, chosen by measurement (README,
# "Results"): the clipped-surrogate (`ppo`) form against the stored log-probs with
# frozen-critic advantages, at lr 1e-4. The paper's own setting is method=paper; the
# project's own method is method=ours (= avoid). `name: ours` is the paper's name for its
# objective, which the reproduced tables and figures keep.
name: ours
split: ours
steps: 500
lr: 1.0e-4
alpha: 1.0
beta: 0.1
policy_loss: ppo
forget_batch_size: 64
retain_batch_size: 64
max_kl: 0.05          # stop at the last check within this mean KL(pi0 || pi) on stored states (0: off; docs/do_no_harm.md)
