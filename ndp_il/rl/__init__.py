"""NDP in reinforcement learning: the paper's PPO experiments (``ndp-il rl train``).

Notation (as in the paper and :mod:`ndp_il.dmp`): ``s`` observation, ``a`` action, ``y`` the
task's DMP state (:class:`ndp_il.envs.registry.DMPState`, in action units ``u``), ``y0`` its
start, ``g`` the goal, ``w (D, N)`` the basis weights of ``N`` basis functions, ``x`` the
phase, ``tau`` the temporal scale, ``alpha_z`` the stiffness (``beta_z = alpha_z / 4``),
``k`` the control steps of one plan (a *chunk*; ``j = 0 .. k - 1`` its sub-step index) and
``m`` the Euler steps the DMP integrates per chunk.

One concept per module:

- :mod:`~ndp_il.rl.settings`: :class:`~ndp_il.rl.settings.RLSettings`, the paper's appendix
  and the per-task ``N`` and ``alpha_z``.
- :mod:`~ndp_il.rl.chunk_env`: :class:`~ndp_il.rl.chunk_env.ChunkEnv`, the gymnasium wrapper
  whose every control step is one PPO sample, the policy queried at ``j = 0``.
- :mod:`~ndp_il.rl.stale_reward`: the sub-step reward of the world observed once per chunk.
- :mod:`~ndp_il.rl.policies`: the SB3 policies (NDP, PPO-multi, PPO) and the multi-action
  critic.
- :mod:`~ndp_il.rl.training`: :func:`~ndp_il.rl.training.train_rl`, SB3's PPO with
  checkpoints, exact resume, metrics and a progress bar.
"""
