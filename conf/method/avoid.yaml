# Our method (trl_unlearn.methods.avoid): fit a bootstrapped critic ensemble on the stored
# data, tilt the agent's policy away from the actions that lead into the region as far
# as the ensemble agrees, within a KL budget, distil it back, and keep a round only if
# the data estimates that it lowers the occupancy and keeps the return; then check the kept
# edit on fresh episodes in the env (env_steps; method=avoid_offline: stored data alone).
# See README, "Methods", and docs/do_no_harm.md. Its settings, their defaults and
# ranges: trl_unlearn.methods.avoid.AvoidanceConfig (avoid_schema); on LunarLander it runs
# as method=avoid_lunarlander.
defaults:
  - avoid_schema
  - _self_
