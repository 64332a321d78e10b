# avoid, with its edit checked in the env before it is handed back: fresh episodes of the
# edited agent (sampled actions) within method.env_steps, counted and never exceeded, must
# show the return kept (within return_tolerance) and the FRF lowered, each by `confidence`
# standard errors, against the start agent's stored episodes; otherwise the agent comes back
# unchanged. Stored data alone missed falls of 5-17% of the sampled return on held-out
# agents (docs/do_no_harm.md); what this check was measured to catch: README, "Results".
defaults:
  - avoid
  - _self_
env_steps: 20000
