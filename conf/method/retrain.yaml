# The paper's full-retraining baseline: a fresh agent trained from scratch on the
# region-shaped reward (see method=finetune for `shaping`).
name: retrain
env_steps: 500000
shaping: replace
penalty: -1.0
eval_every_frames: 10000
checkpoint_every: 50000  # frames between resumable checkpoints in the run folder
