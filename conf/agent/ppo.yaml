# The paper's PPO agent and training settings: the fields of trl_unlearn.app.config.AgentConfig
# (trl_unlearn.agents.training.PPOConfig), their defaults and ranges. Changing any PPO setting names
# a different agent: it is trained (and cached) instead of the shipped one.
total_frames: ${env.pretrain_frames}
