# The paper's fine-tuning baseline: PPO from the same agent, with the environment,
# on a reward shaped in the region, at the pre-training hyper-parameters.
# shaping=replace sets the reward to `penalty` in the region, as the authors' public
# code does (a CartPole agent may then prefer to end the episode); shaping=add adds it.
name: finetune
env_steps: 50000
shaping: replace
penalty: -1.0
eval_every_frames: 2000
checkpoint_every: 50000  # frames between resumable checkpoints in the run folder
