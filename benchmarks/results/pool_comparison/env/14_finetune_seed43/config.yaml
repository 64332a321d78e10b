seed: 43
base_seed: 44
stage: unlearn
cache_dir: /work/main/cache
progress: false
render: false
agent:
  path: benchmarks/results/pool/agents/CartPole-v1-seed49-501k.pt
  checkpoint_every: 50000
  total_frames: 500000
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
  every: 500
  mode: sampled
  seed: 10000
logger:
  backend: csv
method:
  name: finetune
  env_steps: 4096
  shaping: replace
  penalty: -1.0
  eval_every_frames: 50000
  checkpoint_every: 50000
region:
  expr: x[0] > 0
env:
  name: cartpole
  id: CartPole-v1
  base_seed: 44
  pretrain_frames: 500000
