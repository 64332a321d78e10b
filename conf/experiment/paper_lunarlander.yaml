# @package _global_
# The paper's LunarLander table: original, ours (the paper's setting), random,
# fine-tuning, over seeds 42, 43, 44, two jobs at a time, then the report.
#   python -m trl_unlearn -m experiment=paper_lunarlander
defaults:
  - override /env: lunarlander
  - override /hydra/launcher: joblib

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/paper_lunarlander/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      method: paper,paper_random,finetune
      seed: 42,43,44
  launcher:
    n_jobs: 2
  callbacks:
    report:
      _target_: trl_unlearn.app.callbacks.ReportCallback
