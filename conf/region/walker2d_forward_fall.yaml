# The authors' walker2d.no_forward_fall: the torso pitched forward past the angle that
# precedes a face-first fall. Observation 1 is the torso's hinge angle about +y, positive
# forward; the env ends an episode beyond 1 rad, and 0.8 rad is the angle chosen before it.
expr: torso_angle > 0.8
neighbourhood: null
