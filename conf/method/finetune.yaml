# The paper's fine-tuning baseline: PPO from the same agent, with the environment,
# on a reward shaped in the region, at the pre-training hyper-parameters (agent.*).
# shaping=replace sets the reward to `penalty` in the region, as the authors' public
# code does (a CartPole agent may then prefer to end the episode); shaping=add adds it.
# Settings, defaults and ranges: trl_unlearn.methods.env_ppo.EnvPPOConfig (finetune_schema).
defaults:
  - finetune_schema
  - _self_
