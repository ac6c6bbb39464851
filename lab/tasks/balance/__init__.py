"""The biped's balance task of [Park 2004] section 3: keep the ZMP inside the feet under a push.

- :mod:`.encoding`: the 297 states, 3 actions and rewards of section 3.2 (Fig. 6 bins);
- :mod:`.task`: the trial (push, constraints, control every 20 ms) in the biped's world;
- :mod:`.learning`: 800 learning and 80 test trials with Q-learning or two-mode Q-learning;
- :mod:`.env`: the task as a Gymnasium environment (``qlab/Balance-v0``);
- :mod:`.results`: the results file (learned tables, test counts, recorded trials);
- :mod:`.gif`: a test trial rendered in the simulator as a GIF.
"""
