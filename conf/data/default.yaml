# The trajectory store: episodes of the base agent with sampled actions.
episodes: 1000
seed: 0                      # the store's episode seeds (shared by all unlearning seeds)
min_region_fraction: 0.0     # forget trajectory: > this fraction of steps in the region (0: any step)
path: null                   # a store to use instead of the cached one
