# The paper's full-retraining baseline: a fresh agent trained from scratch on the
# region-shaped reward (see method=finetune for `shaping`).
defaults:
  - retrain_schema
  - _self_
env_steps: 500000
eval_every_frames: 10000
