# The project's own method: `avoid` (conf/method/avoid.yaml, trl_unlearn/methods/avoid.py),
# steering the agent out of the region from stored data alone, only as far as the data
# supports, declining where it cannot (docs/do_no_harm.md). The paper's objective is
# method=paper (its exact setting) and method=paper_tuned (this project's tuning of it).
defaults:
  - avoid
  - _self_
