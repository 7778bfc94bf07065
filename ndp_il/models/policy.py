"""The one contract of every model, digit or robot (LeRobot's ``PreTrainedPolicy`` shape).

A model is a checked config dataclass (``config_class``) plus an ``nn.Module`` with

- ``loss(batch) -> (loss, logs)``: the training objective on a batch of the model's data
  module (:mod:`ndp_il.training.digit_data`, :mod:`ndp_il.training.robot_data`), ``logs`` a
  dict of floats;
- ``reset()``: forget the state of an episode (a robot policy's action queue);
- ``select_action(observation) -> action``: what to do now, with no gradient. A digit model's
  "action" is the whole pen trajectory ``y (B, T + 1, 2)`` of one DMP (k = T); a robot policy's
  is the next action ``a (B, act_dim)``, taken from a queue of ``k`` actions that it refills
  every ``k`` steps (ACT's action chunking is NDP's replanning).

Class attributes set by :func:`ndp_il.models.registry.register_model`: ``model_name`` and
``kind`` (``"digits"`` or ``"robot"``).
"""

from __future__ import annotations

import torch
from torch import nn


class Policy(nn.Module):
    """Base class of every registered model."""

    config_class: type
    model_name: str
    kind: str

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss on ``batch`` and logs."""
        raise NotImplementedError

    def reset(self) -> None:
        """Start a new episode (default: nothing to forget)."""

    @torch.no_grad()
    def select_action(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        """The action for ``observation`` (a batch dict of the model's inputs)."""
        raise NotImplementedError

    def prepare_targets(self, train, others) -> None:
        """Hook before training: derive targets from the data (CNN-DMP fits its DMPs)."""

    def parameter_count(self) -> int:
        """Number of trainable parameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)
