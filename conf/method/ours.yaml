# The project's own method: `avoid` (conf/method/avoid.yaml, trl_unlearn/methods/avoid.py),
# steering the agent out of the region from its stored data, only as far as the data
# supports, its edit checked on fresh episodes in the env, declining where either cannot
# support it (docs/do_no_harm.md). The paper's objective is
# method=paper (its exact setting) and method=paper_tuned (this project's tuning of it).
defaults:
  - avoid
  - _self_
