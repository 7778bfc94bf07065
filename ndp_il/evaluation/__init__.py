"""Stage 3: scoring checkpoints.

Digits: the paper's px^2 metric per sample and class, and MuJoCo tracing of the predicted
trajectories ``y``. Robots: seeded rollouts in the task (success rate with a Wilson interval,
returns, MP4s). Reads checkpoints through :mod:`ndp_il.training.checkpoint`.
"""
