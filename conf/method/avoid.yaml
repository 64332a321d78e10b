# Our method (trl_unlearn.avoidance): fit region-cost critics on the stored data,
# tilt the agent's policy away from the actions that lead into the region within a
# KL budget, and distil it back, from stored data alone. See README, "Methods".
name: avoid
steps: 500             # policy gradient steps (distillation)
lr: 1.0e-3
batch_size: 256
kl_budget: 0.1         # mean KL(target || policy) in nats per round: how far the policy may move
rounds: 2              # policy iteration: after the first edit, the critics are re-fitted to the new policy (fitted Q evaluation)
support_quantile: 0.01 # leaving the data's [q, 1-q] box (per dimension) costs like the region (0: off)
beta: 0.0              # anchor weight; the KL budget already bounds the change
cost_gamma: 0.99       # discount of the region occupancy-to-go
critic_steps: 3000     # regression steps per critic (counted apart in metrics.json)
critics: 3             # independently seeded critics whose advantages are averaged
critic_lr: 1.0e-3
critic_hidden: 64      # units per hidden layer of each critic (64: as good as 128 on the pool, 0.60 of the time per step; README)
evaluation_steps: 2000 # fitted-Q-evaluation steps per critic in each round after the first
