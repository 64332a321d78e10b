# The authors' halfcheetah.no_sprint: running faster forward than 5 m/s, the corpus's own
# threshold (observation 8 is the root's forward velocity).
expr: forward_velocity > 5
neighbourhood: null
