# avoid from stored data alone: no env step, for an agent whose env you cannot run. Its edits
# are kept on the stored data's estimates only, which missed falls of 5-17% of the sampled
# return on held-out agents (docs/do_no_harm.md); read the returns before using the agent.
defaults:
  - avoid
  - _self_
env_steps: 0
