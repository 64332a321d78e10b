# Cart position (observation 0) on the right half of the track.
expr: x[0] > 0
# Where method=avoid may change the policy (an expression containing the region):
# everywhere, since a cart drifts into the right half over many steps.
neighbourhood: null
