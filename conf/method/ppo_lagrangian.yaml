# The constrained fine-tuning a practitioner would reach for: PPO from the agent on the env's
# own reward, the region's steps a cost held below method.cost_limit by a PID-controlled
# Lagrange multiplier, and a KL penalty to the start policy, at the pre-training PPO settings
# (agent.*). Settings, defaults and ranges: trl_unlearn.methods.env_ppo.LagrangianConfig
# (ppo_lagrangian_schema).
defaults:
  - ppo_lagrangian_schema
  - _self_
