"""PPO experts of the robot tasks (throw, pick, push, soccer, faucet).

Notation: ``s`` observation, ``a`` action, ``R`` episode return, success = ``is_success``.
See :mod:`ndp_il.experts.ppo` for training, loading and evaluation and
:mod:`ndp_il.experts.warm_start` for the behaviour-cloning warm start.
"""

from ndp_il.experts.config import PPOConfig
from ndp_il.experts.ppo import (
    PPO_HYPERPARAMETERS,
    SHIPPED_DIR,
    Expert,
    evaluate_expert,
    load_expert,
    plot_training,
    ppo_kwargs,
    train_expert,
)

__all__ = ["PPO_HYPERPARAMETERS", "SHIPPED_DIR", "Expert", "PPOConfig", "evaluate_expert",
           "load_expert", "plot_training", "ppo_kwargs", "train_expert"]
