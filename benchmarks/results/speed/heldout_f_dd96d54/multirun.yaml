hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${method.name}_${env.name}
  sweep:
    dir: /work/runs/f_base
    subdir: ${hydra.job.num}_${method.name}_seed${seed}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: 2
    backend: null
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks:
    failed_jobs:
      _target_: trl_unlearn.report.FailedJobs
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra/launcher=joblib
    - hydra.launcher.n_jobs=2
    - hydra.sweep.dir=/work/runs/f_base
    - hydra.mode=MULTIRUN
    task:
    - seed=42
    - agent.path=/work/cache/pool/CartPole-v1-seed126-301k.pt,/work/cache/pool/CartPole-v1-seed126-401k.pt,/work/cache/pool/CartPole-v1-seed126-501k.pt,/work/cache/pool/CartPole-v1-seed127-301k.pt,/work/cache/pool/CartPole-v1-seed127-401k.pt,/work/cache/pool/CartPole-v1-seed127-501k.pt
    - progress=false
  job:
    name: __main__
    chdir: null
    override_dirname: agent.path=/work/cache/pool/CartPole-v1-seed126-301k.pt,/work/cache/pool/CartPole-v1-seed126-401k.pt,/work/cache/pool/CartPole-v1-seed126-501k.pt,/work/cache/pool/CartPole-v1-seed127-301k.pt,/work/cache/pool/CartPole-v1-seed127-401k.pt,/work/cache/pool/CartPole-v1-seed127-501k.pt,progress=false,seed=42
    id: ???
    num: ???
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: /work/base
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: /work/base/conf
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: null
      env: cartpole
      region: cartpole_right
      method: avoid
      logger: csv
      eval: default
      data: default
      agent: ppo
      tuning: avoid_cartpole
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: joblib
      hydra/output: default
  verbose: false
method:
  name: avoid
  steps: 500
  lr: 0.001
  batch_size: 256
  kl_budget: 0.1
  rounds: 2
  support_quantile: 0.01
  beta: 0.0
  cost_gamma: 0.99
  critic_steps: 3000
  critics: 5
  critic_lr: 0.001
  critic_hidden: 64
  evaluation_steps: 2000
  confidence: 1.0
  min_evidence: 2.0
  max_region_share: 0.9
  return_tolerance: 0.05
  env_steps: 20000
  action_samples: 16
  seed: null
env:
  name: cartpole
  id: CartPole-v1
  base_seed: 44
  pretrain_frames: 500000
  features: {}
region:
  expr: x[0] > 0
  neighbourhood: null
agent:
  total_frames: ${env.pretrain_frames}
  frames_per_batch: 2048
  num_envs: 8
  epochs: 10
  minibatch_size: 64
  lr: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 0.01
  critic_coeff: 0.5
  max_grad_norm: 0.5
  normalize_advantage: true
  compile: false
  path: null
  checkpoint_every: 50000
data:
  episodes: 1000
  seed: 0
  min_region_fraction: 0.0
  forget_rule: any
  forget_threshold: 0.0
  path: null
eval:
  episodes: 100
  curve_episodes: 20
  every: 25
  mode: sampled
  seed: 10000
logger:
  backend: csv
  offline: null
seed: 42
base_seed: ${env.base_seed}
stage: unlearn
cache_dir: ${oc.env:TRL_UNLEARN_CACHE,"~/.cache/trl_unlearn"}
progress: false
render: false
