"""PPO experts of the robot tasks (throw, pick, push, soccer, faucet).

Notation: ``s`` observation, ``a`` action, ``R`` episode return, success = ``is_success``.
See :mod:`ndp_il.experts.ppo` for the paper's PPO settings and model,
:mod:`ndp_il.experts.training` for training, :mod:`ndp_il.experts.card` for the expert
folder (checkpoints, card, loading and evaluation), :mod:`ndp_il.experts.plots` for the
learning curves and :mod:`ndp_il.experts.warm_start` for the behaviour-cloning warm start.
"""

from ndp_il.experts.card import SHIPPED_DIR, Expert, evaluate_expert, load_expert
from ndp_il.experts.config import PPOConfig
from ndp_il.experts.plots import plot_training
from ndp_il.experts.ppo import PPO_HYPERPARAMETERS, ppo_kwargs
from ndp_il.experts.training import train_expert

__all__ = ["PPO_HYPERPARAMETERS", "SHIPPED_DIR", "Expert", "PPOConfig", "evaluate_expert",
           "load_expert", "plot_training", "ppo_kwargs", "train_expert"]
