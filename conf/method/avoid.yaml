# Our method (trl_unlearn.avoidance): fit a bootstrapped critic ensemble on the stored
# data, tilt the agent's policy away from the actions that lead into the region as far
# as the ensemble agrees, within a KL budget, distil it back, and keep a round only if
# the data estimates that it lowers the occupancy and keeps the return; from stored data
# alone. See README, "Methods", and docs/do_no_harm.md.
name: avoid
steps: 500             # policy gradient steps (distillation)
lr: 1.0e-3
batch_size: 256
kl_budget: 0.1         # upper bound on the mean KL(target || policy) in nats per round: how far the policy may move
rounds: 2              # policy iteration: after the first edit, the critics are re-fitted to the new policy (fitted Q evaluation)
support_quantile: 0.01 # leaving the data's [q, 1-q] box (per dimension) costs like the region (0: off)
beta: 0.0              # anchor weight; the KL budget already bounds the change
cost_gamma: 0.99       # discount of the region occupancy-to-go
critic_steps: 3000     # regression steps per critic (counted apart in metrics.json)
critics: 5             # ensemble members, each fitted on a bootstrap resample of the stored episodes
critic_lr: 1.0e-3
critic_hidden: 64      # units per hidden layer of each critic (64: as good as 128 on the pool, 0.60 of the time per step; README)
evaluation_steps: 2000 # fitted-Q-evaluation steps of the ensemble in each round after the first
confidence: 1.0        # ensemble standard deviations an advantage, and a round's estimated effect, must clear
max_region_share: 0.9  # decline when more stored steps than this lie in the region (the agent lives there)
return_tolerance: 0.05 # a round is undone if the data estimates it costs more than this share of the return
min_evidence: 2.0      # standard errors by which the critics' out-of-bag action skill must exceed zero, or avoid declines (0: off)
