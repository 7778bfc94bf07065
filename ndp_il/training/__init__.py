"""Stage 2: behaviour cloning, one loop for every model and dataset kind.

The loop (:mod:`~ndp_il.training.loop`) reads a dataset through the data module of its kind
(digits: images -> trajectories ``y`` from ``y0``; robots: observations ``s`` -> actions
``a``), writes whole-epoch checkpoints (:mod:`~ndp_il.training.checkpoint`) and resumes them
exactly. Imports data, models and envs; never evaluation or studies.
"""
