"""Stage 1 of the robot pipeline: roll a policy (a shipped PPO expert) out into a dataset.

Notation: observation ``s``, action ``a``, reward ``r``; episode ``i`` resets with
``seed + i``. Produces LeRobot v3.0 datasets through :mod:`ndp_il.data`; knows nothing of
training or evaluation.
"""
