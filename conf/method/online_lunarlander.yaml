# method=online as it runs on env=lunarlander (tuning/ours_lunarlander.yaml, tuning/online_lunarlander.yaml):
# LunarLander's returns spread widely (sd about 120 sampled), so a round's 20,000 env steps (about 60
# episodes) read a return's lower bound some 15 points under its mean. Judged at the check's 5%, the
# rounds undid candidates that were not worse and stalled (the shipped agent declined at 134K env steps);
# judged at 20% they go on from them, and the check, of 160,000 env steps (about 230 sampled episodes
# and 115 of the most likely actions), holds the return to 95% of the start's. Measured on the
# shipped agent only (benchmarks/results/lunarlander_ours/README.md); 320,000 is above issue 33's
# 200,000-step goal.
defaults:
  - online
  - _self_
env_steps: 320000
round_steps: 20000
deterministic_steps: 10000
check_steps: 160000
round_return_tolerance: 0.2
