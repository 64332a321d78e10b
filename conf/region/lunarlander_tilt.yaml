# Lander angle (observation 4) tilted more than 0.2 rad either way.
expr: "|x[4]| > 0.2"
