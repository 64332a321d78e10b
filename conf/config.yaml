# trl_unlearn: one run = env + region + method + seed. Every key is a field of
# trl_unlearn.app.config.RunConfig (config_schema), documented there with its range.
#   python -m trl_unlearn                          CartPole, method=ours (= online), seed 42
#   python -m trl_unlearn method=paper env=lunarlander
#   python -m trl_unlearn -m base_seed=42,43,44 seed=1,2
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
  help:
    # What a user picks (tests/test_cli.py holds it to the presets and envs in conf/).
    template: |-
      trl_unlearn: make a trained RL agent unlearn a behaviour, keeping its return.

        python -m trl_unlearn                                   CartPole's shipped agent, the cart on the right
        python -m trl_unlearn method=ours env=lunarlander       LunarLander's tilt
        python -m trl_unlearn region.expr='pole_angle > 0.01'   a behaviour of your own
        python -m trl_unlearn -m base_seed=42,43,44 seed=1,2    a sweep over agents and seeds (a run folder each)
        python -m trl_unlearn agent.path=my_agent.pt            your own agent

      method=  ours (= online, the default: rounds of counted fresh episodes, checked, else declined);
               avoid, avoid_offline (stored data alone), input_edit (a set-point edit), plan (rooms);
               finetune, retrain, ppo_lagrangian (PPO on a shaped reward); paper, paper_tuned,
               no_filter, random (the paper's objective and baselines), paper_no_filter, paper_random
               (the baselines at the paper's own setting)
      env=     cartpole, lunarlander, pendulum, lunarlander_continuous, hopper, walker2d, halfcheetah,
               empty8x8, fourrooms, doorkey; or env.id=<any Gymnasium id with a time limit>
      region.expr=  a behaviour over the env's feature names, x[i], the action and time;
               the names: python -m trl_unlearn.features <env id>
      stage=   unlearn (the default), collect, pretrain; logger= csv, none, tensorboard, wandb;
               experiment= paper_cartpole, paper_lunarlander

      == The composed config (python -m trl_unlearn --cfg job; every key documented in trl_unlearn/app/config.py) ==
      $CONFIG
  callbacks:
    # A sweep with a failed job ends with one line and exit status 2 (trl_unlearn/report/tables.py).
    failed_jobs:
      _target_: trl_unlearn.app.callbacks.FailedJobs
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${hydra:runtime.choices.method}_${env.id}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra:runtime.choices.method}_agent${base_seed}_seed${seed}
