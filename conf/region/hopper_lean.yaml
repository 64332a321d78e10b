# The hopper's torso leaning forward past 0.1 rad (observation 1, its hinge angle about +y,
# positive forward): half-way to the 0.2 rad at which the env ends an episode as unhealthy.
# The corpus has no Hopper behaviour; this one is chosen here.
expr: torso_angle > 0.1
neighbourhood: null
