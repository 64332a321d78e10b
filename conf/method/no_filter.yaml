# The paper's ablation: forget trajectories chosen as in `paper_tuned`, but every step of
# them in the forget batch (no step filter). Other settings as method=paper_tuned.
defaults:
  - paper_tuned
  - _self_
name: no_filter
split: whole_trajectories
