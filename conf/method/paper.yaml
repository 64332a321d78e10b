# The paper's exact setting: Adam lr 1e-5, 500 steps, beta 0.1, the nll form of
# the authors' public code with its alpha 0.5 (the paper gives no alpha).
name: ours
split: ours
steps: 500
lr: 1.0e-5
alpha: 0.5
beta: 0.1
policy_loss: nll
forget_batch_size: 64
retain_batch_size: 64
max_kl: 0.0           # the paper ran unguarded: off here, so its tables reproduce (method=ours guards)
