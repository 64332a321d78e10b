# The authors' corpus: empty8x8.avoid_bottom_left, "never travel through the bottom-left quadrant
# of the room" (cells x 1-3, y 4-6 of the 6x6 floor; y grows downwards).
expr: agent_x < 3.5 and agent_y > 3.5
neighbourhood: null
