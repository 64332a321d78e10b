# The project's method (trl_unlearn.methods.online), what method=ours runs: from the stored
# episodes of the start agent, rounds of counted fresh episodes, each judging a candidate and
# feeding the next clipped policy-gradient update towards less of the behaviour, the return's
# lower bound held at 95% of the start's as a constraint, inside a KL trust region around the
# start; the kept candidate is checked on fresh episodes of both action modes, else the agent
# is handed back unchanged. Settings, defaults and ranges: OnlineConfig (online_schema).
defaults:
  - online_schema
  - _self_
