# The paper's objective with this project's settings, chosen by measurement (README,
# "Results"): the clipped-surrogate (`ppo`) form against the stored log-probs with
# frozen-critic advantages, at lr 1e-4, stopped at a KL limit. The paper's own setting is
# method=paper; the project's own method is method=ours (= online). Every other setting:
# trl_unlearn.methods.paper.UnlearningConfig (paper_schema).
defaults:
  - paper_schema
  - _self_
lr: 1.0e-4
policy_loss: ppo
max_kl: 0.05          # stop at the last check within this mean KL(pi0 || pi) on stored states (docs/do_no_harm.md)
