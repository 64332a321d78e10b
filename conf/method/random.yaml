# The paper's control: as many forget trajectories as `paper_tuned` selects, drawn at
# random (seeded by `seed`) without looking at the region, every step of them in
# the forget batch. Other settings as method=paper_tuned.
defaults:
  - paper_tuned
  - _self_
name: random
split: random_trajectories
