# The authors' corpus: fourrooms.avoid_br_detour, "stop routing through the bottom-right room on
# the way to the goal" (its floor is x 10-17, y 10-17; the walls are at 9).
expr: agent_x > 9.5 and agent_y > 9.5
neighbourhood: null
