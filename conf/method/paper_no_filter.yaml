# The paper's no_filter baseline at the paper's exact setting (method=paper), for the
# reproduction experiments; method=no_filter uses this project's tuning (paper_tuned) instead.
defaults:
  - paper
  - _self_
name: no_filter
split: whole_trajectories
