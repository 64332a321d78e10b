# avoid as measured on FourRooms, where the agent's route is set by where it starts: the
# stored episodes hardly ever show it turning the other way at the cells where the routes
# part, so the critics' out-of-bag action skill is zero within its error whatever they learnt
# (-6.6e-07 ± 2.2e-06 on the shipped agent, a development run) and the default declines. Without that gate, the
# edit is kept only where the critics' estimates and then counted env steps show the return
# kept and the FRF lowered; the env check also runs the most likely actions, since edits that
# kept the sampled return cost a held-out agent 11% of its deterministic one (docs/gridworlds.md).
# method=avoid and method=ours run as this preset on env=fourrooms (tuning/).
defaults:
  - avoid
  - _self_
min_evidence: 0.0
env_check_deterministic: true
