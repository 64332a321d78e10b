# Evaluation before/after (both action modes) and the curve during unlearning.
episodes: 100          # before/after, per action mode
curve_episodes: 20     # each curve point
every: 25              # unlearning steps between curve points
mode: sampled          # the mode the headline numbers use: sampled | deterministic
seed: 10000            # episode seeds are seed + run seed
