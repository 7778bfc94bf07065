"""The paper's NN baseline for robots: an MLP from the observation ``s_t`` to the action ``a_t``.

``cnn`` is the same policy on camera frames (:class:`CNNPolicy`, the per-step image baseline).

Trained by behaviour cloning with the mean squared error on ``a_t``; it replans every step
(k = 1). Its trunk has the same shape as NDP's (``layers`` x ``hidden`` ReLU), which is what
"roughly the same capacity" means here; only the output layer differs (``act_dim`` outputs
against NDP's ``dim * (N + 1)``); ``ndp-il train`` prints the parameter count and the
checkpoint's ``config.json`` records it. With ``y = action`` (data of no task) it predicts the
normalised action (:meth:`~ndp_il.models.robot_base.RobotPolicy.to_units`).
"""

from __future__ import annotations

from dataclasses import dataclass

from ndp_il.core.config import StrictConfig, option
from ndp_il.models.registry import register_model
from ndp_il.models.robot_base import (
    GRIPPER_MODES,
    INPUTS,
    Y_CHOICES,
    RobotPolicy,
    masked_mse,
)


@dataclass(frozen=True)
class MLPConfig(StrictConfig):
    """Options of the ``mlp`` robot policy."""

    hidden: int = option(256, low=1, high=4096)
    layers: int = option(2, low=1, high=16)
    inputs: str = option("state", choices=INPUTS)
    gripper: str = option("auto", choices=GRIPPER_MODES)
    y: str = option("auto", choices=Y_CHOICES)


@register_model("mlp", "robot")
class MLPPolicy(RobotPolicy):
    """``s -> a`` every step."""

    config_class = MLPConfig

    def __init__(self, config: MLPConfig, task: str | None = None, normalizer=None, camera=None,
                 *, spec=None, layout=None):
        super().__init__(config, task, normalizer, camera, spec=spec, layout=layout)
        self.net = self.trunk(self.spec.act_dim)

    @property
    def chunk(self) -> int:  # noqa: D102
        return 1

    def predict_chunk(self, inputs):  # noqa: D102
        return self.net(self.features(inputs))[:, None]

    def loss(self, batch):
        """MSE of ``a_t``."""
        prediction = self.predict_chunk(batch)
        loss = masked_mse(prediction, self.to_units(batch["actions"][:, :1]), batch["mask"][:, :1])
        return loss, {"action_mse": float(loss.detach())}


@dataclass(frozen=True)
class CNNPolicyConfig(StrictConfig):
    """Options of the ``cnn`` robot policy (camera frames, always)."""

    hidden: int = option(256, low=1, high=4096)
    layers: int = option(2, low=1, high=16)
    gripper: str = option("auto", choices=GRIPPER_MODES)
    y: str = option("auto", choices=Y_CHOICES)


@register_model("cnn", "robot")
class CNNPolicy(MLPPolicy):
    """The image baseline: camera frame + robot state -> ``a`` every step (k = 1)."""

    config_class = CNNPolicyConfig
    requires_images = True
