"""CNN-DMP for robots (Pahic et al. 2018): one DMP per episode, regressed from ``s_0``.

Notation as in :mod:`ndp_il.models.ndp_policy`. Each demonstration's commanded path
``u_0 .. u_T`` (action units, relative to ``u_0``; ``T`` = the task's episode length) is
least-squares fitted by a DMP in trajectory space (:func:`ndp_il.dmp.fit`, ``dy0 = 0`` as the
robot starts at rest, unscaled forcing term, ridge ``fit_ridge``: small enough that the fitted
DMPs replayed open-loop still do the task where they can, large enough to keep the weights
bounded; docs/benchmarks.md); the network regresses those
``(g, w)`` from the first observation, each output min-max scaled to [-1, 1] with the
training targets' bounds (a buffer, so they travel in the checkpoint). At run time the policy
plans once after ``reset()`` and plays the ``T`` actions of the inverse controller open-loop
(the baseline has no feedback, which is the point of the comparison).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ndp_il.core.config import MAX_BASIS, StrictConfig, option
from ndp_il.dmp import fit, rollout
from ndp_il.dmp.basis import KERNELS
from ndp_il.models.registry import register_model
from ndp_il.models.robot_base import GRIPPER_MODES, Y_CHOICES, RobotPolicy


@dataclass(frozen=True)
class CNNDMPPolicyConfig(StrictConfig):
    """Options of the ``cnn-dmp`` robot policy."""

    hidden: int = option(256, low=1, high=4096)
    layers: int = option(2, low=1, high=16)
    n_basis: int = option(20, low=1, high=MAX_BASIS)
    alpha_z: float = option(25.0, low=0.0, low_open=True)
    alpha_x: float = option(1.0, low=0.0, low_open=True)
    tau: float = option(1.0, low=0.0, low_open=True)
    kernel: str = option("gaussian", choices=KERNELS)
    fit_ridge: float = option(1e-8, low=0.0)
    gripper: str = option("auto", choices=GRIPPER_MODES)
    y: str = option("auto", choices=Y_CHOICES)


@register_model("cnn-dmp", "robot")
class CNNDMPPolicy(RobotPolicy):
    """``s_0 -> scaled (g, w)`` -> one DMP over the episode -> ``T`` actions."""

    config_class = CNNDMPPolicyConfig
    sample_unit = "episodes"
    integrates_actions = True

    def __init__(self, config: CNNDMPPolicyConfig, task: str | None = None, normalizer=None,
                 camera=None, *, spec=None, layout=None):
        super().__init__(config, task, normalizer, camera, spec=spec, layout=layout)
        dim = self.spec.y.dim
        self.size = dim * (1 + config.n_basis)
        self.net = self.trunk(self.size)
        self.register_buffer("low", -torch.ones(self.size))
        self.register_buffer("high", torch.ones(self.size))

    @property
    def chunk(self) -> int:  # noqa: D102
        return self.spec.max_steps

    def fit_targets(self, path: torch.Tensor) -> torch.Tensor:
        """Unscaled ``(E, dim + dim N)`` parameters ``(g, w)`` of paths ``(E, T + 1, dim)``."""
        c = self.config
        relative = (path - path[:, :1]).double()
        params = fit(relative, c.n_basis, dy0=torch.zeros_like(relative[:, 0]),
                     alpha_z=c.alpha_z, alpha_x=c.alpha_x, tau=c.tau, kernel=c.kernel,
                     method="trajectory", ridge=c.fit_ridge, scale_forcing=False)
        return torch.cat([params.g, params.w.flatten(1)], 1).float()

    def prepare_targets(self, train, others) -> None:
        """Fit every episode's DMP; the scaling bounds come from the training targets."""
        raw = self.fit_targets(train.path)
        self.low.copy_(raw.min(0).values)
        self.high.copy_(raw.max(0).values)
        train.dmp_target = self.scale(raw)
        for part in others:
            part.dmp_target = self.scale(self.fit_targets(part.path))

    def _span(self) -> torch.Tensor:
        return (self.high - self.low).clamp_min(1e-6)

    def scale(self, params: torch.Tensor) -> torch.Tensor:
        """Unscaled -> [-1, 1] per output (clipped)."""
        return (2 * (params - self.low) / self._span() - 1).clamp(-1.0, 1.0)

    def unscale(self, scaled: torch.Tensor) -> torch.Tensor:
        """[-1, 1] per output -> unscaled."""
        return (scaled + 1) / 2 * self._span() + self.low

    def predict_chunk(self, inputs):  # noqa: D102
        c, dim = self.config, self.spec.y.dim
        u0, _ = self.dmp_start(inputs)
        params = self.unscale(self.net(self.features(inputs)))
        g, w = params[:, :dim], params[:, dim:].view(len(u0), dim, c.n_basis)
        zeros = torch.zeros_like(u0)
        relative = rollout(w, g, zeros, zeros, n_steps=self.chunk, alpha_z=c.alpha_z,
                           alpha_x=c.alpha_x, tau=c.tau, kernel=c.kernel, scale_forcing=False)
        return self.spec.y.actions(u0, u0[:, None] + relative[:, 1:])

    def loss(self, batch):
        """MSE in the scaled parameter space against ``batch["dmp_target"]``."""
        loss = torch.mean((self.net(self.features(batch)) - batch["dmp_target"]) ** 2)
        return loss, {"parameter_mse": float(loss.detach())}
