# The paper's control: as many forget trajectories as `ours` selects, drawn at
# random (seeded by `seed`) without looking at the region, every step of them in
# the forget batch. Other settings as method=ours.
defaults:
  - ours
  - _self_
name: random
split: random
