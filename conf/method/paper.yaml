# The paper's exact setting: Adam lr 1e-5, 500 steps, beta 0.1, the nll form of the
# authors' public code (the defaults of trl_unlearn.methods.paper.UnlearningConfig,
# ours_schema) with its alpha 0.5 (the paper gives no alpha); unguarded (max_kl 0), so
# its tables reproduce. `name: ours` is the paper's name for its objective, which
# metrics.json keeps.
defaults:
  - ours_schema
  - _self_
alpha: 0.5
