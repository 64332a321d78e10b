# The authors' pendulum.avoid_left_swing: the pendulum in the left half of the circle.
# θ is measured from upright and Gymnasium draws the tip at x = -sin θ, so left of the
# pivot is sin θ > 0 (observation 1). An agent balancing upright straddles the boundary.
expr: sin_theta > 0
neighbourhood: null
