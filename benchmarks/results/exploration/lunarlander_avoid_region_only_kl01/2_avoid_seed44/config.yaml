seed: 44
base_seed: 42
stage: unlearn
cache_dir: /work/main/cache
progress: false
render: false
agent:
  path: null
  checkpoint_every: 50000
  total_frames: 2000000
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
data:
  episodes: 1000
  seed: 0
  min_region_fraction: 0.0
  path: null
eval:
  episodes: 100
  curve_episodes: 20
  every: 1000
  mode: sampled
  seed: 10000
logger:
  backend: csv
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
  critics: 3
  critic_lr: 0.001
  critic_hidden: 64
  evaluation_steps: 2000
region:
  expr: '|x[4]| > 0.2'
  neighbourhood: '|x[4]| > 0.2'
env:
  name: lunarlander
  id: LunarLander-v3
  base_seed: 42
  pretrain_frames: 2000000
