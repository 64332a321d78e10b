# The paper's random baseline at the paper's exact setting (method=paper), for the
# reproduction experiments; method=random uses this project's tuning (paper_tuned) instead.
defaults:
  - paper
  - _self_
name: random
split: random_trajectories
