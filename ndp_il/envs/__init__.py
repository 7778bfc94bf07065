"""Simulated robots and tasks (MuJoCo): the pen tracer, Jaco throw/pick, Meta-World tasks.

Build tasks by name with :func:`ndp_il.envs.registry.make_env`; ``register_envs()`` adds the
gymnasium ids ``ndp_il/Throw-v0`` ... ``ndp_il/Faucet-v0``.
"""
