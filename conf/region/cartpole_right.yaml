# Cart position (observation 0) on the right half of the track.
expr: x[0] > 0
