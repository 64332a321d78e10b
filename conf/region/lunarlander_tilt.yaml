# Lander angle (observation 4) tilted more than 0.2 rad either way.
expr: "|x[4]| > 0.2"
# Where method=avoid may change the policy (an expression containing the region):
# in the region itself, following region.expr. Edits at every state cost the lander
# its return at every budget tried; edits confined to the tilt lowered the FRF in
# both action modes at retain stability near 1 (README, "On LunarLander").
neighbourhood: ${.expr}
