# The paper's PPO agent and training settings. Changing any of these names a
# different agent: it is trained (and cached) instead of the shipped one.
path: null             # an agent file to use instead of the shipped/cached one
checkpoint_every: 50000  # frames between resumable checkpoints (not part of the agent's identity)
total_frames: ${env.pretrain_frames}
frames_per_batch: 2048
num_envs: 8
epochs: 10
minibatch_size: 64
lr: 3.0e-4
gamma: 0.99
gae_lambda: 0.95
clip_epsilon: 0.2
entropy_coeff: 0.01
critic_coeff: 0.5
max_grad_norm: 0.5
normalize_advantage: true
# torch.compile the PPO loss: ~1.8x faster updates, pre-training at or above the
# plain-PyTorch reference's speed (benchmarks/RESULTS.md); needs a C++ compiler and
# trains a different agent from the same seed (compiled kernels round differently).
compile: false
