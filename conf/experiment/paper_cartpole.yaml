# @package _global_
# The paper's CartPole table: every method over seeds 42, 43, 44, two jobs at a
# time, then the report (written into the sweep folder).
#   python -m trl_unlearn -m experiment=paper_cartpole
# Authors' protocol (default): one base agent (the shipped one), the seed varies
# the unlearning. One base agent per seed: add base_seed='${seed}'.
defaults:
  - override /env: cartpole
  - override /hydra/launcher: joblib

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/paper_cartpole/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      method: paper,paper_no_filter,paper_random,finetune,retrain
      seed: 42,43,44
  launcher:
    n_jobs: 2
  callbacks:
    report:
      _target_: trl_unlearn.app.callbacks.ReportCallback
