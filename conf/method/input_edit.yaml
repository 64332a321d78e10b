# An env-budget method for an agent that lives in the region: the policy is made to see the
# behaviour's features offset or rescaled (an exact edit of its first layer), searched along
# each feature on a few counted fresh episodes, and the chosen edit checked on fresh episodes,
# or declined (trl_unlearn/methods/input_edit.py, docs/env_budget.md).
# Settings, defaults and ranges: trl_unlearn.methods.input_edit.InputEditConfig (input_edit_schema).
defaults:
  - input_edit_schema
  - _self_
