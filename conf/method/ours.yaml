# Our default for the paper's method (chosen by measurement; see README).
name: ours
split: ours
steps: 500
lr: 1.0e-5
alpha: 0.5
beta: 0.1
policy_loss: nll
forget_batch_size: 64
retain_batch_size: 64
