# The authors' corpus: doorkey.no_key_hoarding, "stop picking up the key and then never using it
# to open the door": carrying the key (code 5) with the door still shut for 10 steps in a row.
# Nothing here looks ahead, so "never" is read as "not within 10 steps".
expr: "for 10 steps: carrying == 5 and door_open < 0.5"
neighbourhood: null
