# The paper's ablation: forget trajectories chosen as in `ours`, but every step of
# them in the forget batch (no step filter). Other settings as method=ours.
defaults:
  - ours
  - _self_
name: no_filter
split: no_filter
