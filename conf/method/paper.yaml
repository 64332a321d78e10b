# The paper's exact setting: Adam lr 1e-5, 500 steps, beta 0.1, the nll form of the
# authors' public code (the defaults of trl_unlearn.methods.paper.UnlearningConfig,
# paper_schema) with its alpha 0.5 (the paper gives no alpha); unguarded (max_kl 0), so
# its tables reproduce.
defaults:
  - paper_schema
  - _self_
alpha: 0.5
