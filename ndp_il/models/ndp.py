"""NDP for images (k = T = 300: one DMP for the whole trajectory), trained end to end.

The head predicts the goal ``g (B, 2)`` and basis weights ``w (B, 2, N)`` of a DMP; the
differentiable :class:`ndp_il.dmp.DMPLayer` integrates them from the known start ``y0``; the
loss is the MSE of the integrated trajectory. Output scaling: ``g`` is the raw head output (in
normalised coordinates), ``w = w_scale * head`` with ``w_scale = 1000`` as in the reference
(``w`` is invariant to the coordinate scaling); a short sweep of ``w_scale`` backs that choice
(``docs/benchmarks.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ndp_il.dmp import DMPLayer
from ndp_il.dmp.layer import MODES
from ndp_il.models.config import DMPConfig, option
from ndp_il.models.digit_base import DigitTrajectoryModel
from ndp_il.models.registry import register_model


@dataclass(frozen=True)
class NDPConfig(DMPConfig):
    """Options of the ``ndp`` model (DMP constants as in the paper)."""

    mode: str = option("full", choices=MODES)
    w_scale: float = option(1000.0, low=0.0, low_open=True)


@register_model("ndp", "digits")
class NDPImageModel(DigitTrajectoryModel):
    """Image -> (g, w) -> DMP rollout from y0."""

    config_class = NDPConfig

    def __init__(self, config: NDPConfig = NDPConfig()):
        super().__init__(config, 2 + 2 * config.n_basis)
        self.dmp = DMPLayer(config.n_basis, config.n_steps, alpha_z=config.alpha_z,
                            alpha_x=config.alpha_x, tau=config.tau, kernel=config.kernel,
                            mode=config.mode)

    def dmp_parameters(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Predicted ``g (B, 2)`` and ``w (B, 2, N)``."""
        out = self.features(image)
        g = out[:, :2]
        w = out[:, 2:].view(len(image), 2, self.config.n_basis) * self.config.w_scale
        return g, w

    def forward(self, image: torch.Tensor, y0: torch.Tensor) -> torch.Tensor:  # noqa: D102
        g, w = self.dmp_parameters(image)
        return self.dmp(w, g, y0)
