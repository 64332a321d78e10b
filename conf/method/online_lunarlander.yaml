# method=online as it runs on env=lunarlander (tuning/ours_lunarlander.yaml, tuning/online_lunarlander.yaml):
# LunarLander's returns spread widely (sd about 100 sampled, more for the most likely actions), so
# each round judges a candidate on 20,000 env steps (about 60 episodes), the most likely actions
# on 10,000, and the check gets 40,000, within 200,000 in all.
defaults:
  - online
  - _self_
env_steps: 200000
round_steps: 20000
deterministic_steps: 10000
check_steps: 40000
