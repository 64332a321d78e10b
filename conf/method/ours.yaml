# The project's recommended method: method=online (trl_unlearn/methods/online.py), rounds of
# counted fresh episodes with the return held as a constraint (README, "Methods"). The
# stored-data edit is method=avoid; the paper's objective is method=paper / paper_tuned.
defaults:
  - online
  - _self_
