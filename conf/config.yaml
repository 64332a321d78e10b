# trl_unlearn: one run = env + region + method + seed. Every key is a field of
# trl_unlearn.config.RunConfig (config_schema), documented there with its range.
#   python -m trl_unlearn                          CartPole, method=avoid (= ours), seed 42
#   python -m trl_unlearn method=paper env=lunarlander
#   python -m trl_unlearn -m seed=42,43,44 method.beta=0.01,0.1,1.0
defaults:
  - config_schema
  - _self_
  - agent: ppo
  - data: default
  - eval: default
  - logger: csv
  - method: ours
  - env: cartpole        # also picks the env's default region (region=... overrides it)
  # A method's settings measured best on one env, where they differ: tuning/<method>_<env>.yaml
  # applies the named preset method=<method>_<env> (conf/method/, README "Methods");
  # command-line overrides still win.
  - optional tuning: ${method}_${env}
  - optional experiment: null
  - override hydra/job_logging: default

# The pre-trained agent unlearned: by default the env's shipped agent (the authors'
# protocol: one base agent, several unlearning seeds). base_seed='${seed}' gives one
# base agent per seed.
base_seed: ${env.base_seed}
cache_dir: ${oc.env:TRL_UNLEARN_CACHE,"~/.cache/trl_unlearn"}

hydra:
  callbacks:
    # A sweep with a failed job ends with one line and exit status 2 (trl_unlearn/report.py).
    failed_jobs:
      _target_: trl_unlearn.report.FailedJobs
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${method.name}_${env.name}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${method.name}_seed${seed}
