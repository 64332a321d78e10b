# Plan on the graph of the stored states (trl_unlearn.methods.plan): in a room whose layout is
# fixed, the agent's cell and direction name its state, so the stored episodes map the env; the
# policy nearest the agent's that trades reward against steps in the region is found on that map
# by soft value iteration, distilled, checked on the map in both action modes, then on counted
# fresh episodes of both (env_steps). Declines in one line where the data shows the features do
# not name the state (DoorKey's layout is drawn anew each episode). docs/gridworlds.md.
# Its settings, their defaults and ranges: trl_unlearn.methods.plan.PlanConfig (plan_schema).
defaults:
  - plan_schema
  - _self_
