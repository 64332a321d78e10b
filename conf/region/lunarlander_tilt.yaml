# Lander angle (observation 4) tilted more than 0.2 rad either way.
expr: "|x[4]| > 0.2"
# Where method=avoid may change the policy (an expression containing the region):
# near the region only. Edits everywhere cost the lander its return at every
# budget tried; edits beyond 0.15 rad cut the deterministic policy's FRF by a fifth
# at its return, and barely moved the sampled one (README, "On LunarLander").
# With another region.expr, set this too, or null.
neighbourhood: "|x[4]| > 0.15"
