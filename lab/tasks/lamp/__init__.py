"""The lamp robot's behaviours ([Lamp robot]): states, actions, rewards, subsumption, learning.

- :mod:`.spaces`: Table 1's state (shoulder bin, head bin, distance bin: 1000 states) and the six
  actions (each servo up / down, light on / off).
- :mod:`.rewards`: Table 2's rewards per behaviour, in the reading qlab adopts (docs/lamp.md).
- :mod:`.scenarios`: the learning scenarios (a person walks in; an object is set down) and the
  scripted timelines the coordinator runs.
- :mod:`.backends`: where a tick happens: in the PyBullet scene (on-line, as the paper learned) or
  in a reward database of the lamp's exhaustively executed (state, action) outcomes (off-line).
- :mod:`.learning`: one learning loop for both, the convergence criterion of section 3-1, the
  learning-rate sweep of Fig. 10.
- :mod:`.behaviours`: Ready < person approaching < light on the desk < stop, and the subsumption
  coordinator (section 2-1, Fig. 2).
- :mod:`.env`: a Gymnasium environment of the scene (``qlab/Lamp-v0``).
"""
