# method=online as it runs on env=pendulum (tuning/ours_pendulum.yaml, tuning/online_pendulum.yaml).
# Pendulum's return is mostly its initial state's (sd about 187 sampled), so the rounds and the check
# pair the candidate with the start on the same seeds and action noise (method.paired, null: chosen
# from the stored episodes). The check's sampled half is then split in two, and at the default 6,000
# env steps its 7 episodes each could not see a fall of the FRF (paired SE 0.021): 40,000 are 50 each.
# At the default step size and trust region the rounds stopped at 0.84x the start's FRF (92K env steps);
# at lr 0.005 and kl_budget 2 they went to 0.66x. Measured on the shipped agent only (docs/results.md).
defaults:
  - online
  - _self_
env_steps: 200000
check_steps: 40000
kl_budget: 2.0
lr: 0.005
