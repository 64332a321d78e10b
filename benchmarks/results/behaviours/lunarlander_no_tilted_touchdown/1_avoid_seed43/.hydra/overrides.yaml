- env=lunarlander
- 'region.expr=''|angle| > 0.2 then within 20 steps: left_leg > 0.5 or right_leg >
  0.5'''
- eval.episodes=1000
- progress=False
- eval.every=1000
- seed=43
