"""CNN-DMP baseline (Pahic et al. 2018): regress DMP parameters in parameter space.

Targets are ``(g, w)`` least-squares-fitted to each demonstration by the forcing-term
regression (:func:`ndp_il.dmp.fit` with ``method="forcing"``: ``g`` = last point,
``y0`` = first; ridge ``fit_ridge`` because 30 overlapping Gaussians make the plain least-squares
weights explode through cancellation). As in Pahic et al. the weights are those of the
forcing term *without* the ``(g - y0)`` factor (``scale_forcing=False``): dividing by
``g - y0`` would make them explode wherever a stroke ends near its start (0, 8, the x of a 1).
Each parameter group (``g``, ``w``) is min-max scaled to [-1, 1] with train-set bounds, kept
as a buffer of the model (so they travel in the checkpoint); the loss is the MSE in that
scaled space. The bounds are the raw extremes by default (``bound_quantile = 0``); a positive
``bound_quantile`` uses quantiles instead and clips the scaled targets to [-1, 1]. The default
``fit_ridge = 1e-2`` trades a little fit accuracy for much smaller weights that are easier to
regress (``docs/benchmarks.md``). At evaluation the DMP layer integrates the unscaled
prediction from the known start ``y0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ndp_il.dmp import DMPLayer, fit
from ndp_il.models.config import DMPConfig, option
from ndp_il.models.digit_base import DigitTrajectoryModel
from ndp_il.models.registry import register_model


@dataclass(frozen=True)
class CNNDMPConfig(DMPConfig):
    """Options of the ``cnn-dmp`` model."""

    fit_ridge: float = option(1e-2, low=0.0)
    bound_quantile: float = option(0.0, low=0.0, high=0.49)


@register_model("cnn-dmp", "digits")
class CNNDMPModel(DigitTrajectoryModel):
    """Image -> scaled (g, w) regression; DMP rollout from y0 at evaluation."""

    config_class = CNNDMPConfig

    def __init__(self, config: CNNDMPConfig = CNNDMPConfig()):
        super().__init__(config, 2 + 2 * config.n_basis)
        self.dmp = DMPLayer(config.n_basis, config.n_steps, alpha_z=config.alpha_z,
                            alpha_x=config.alpha_x, tau=config.tau, kernel=config.kernel,
                            scale_forcing=False)
        # [g_low, g_high, w_low, w_high]; set from the training targets before training
        self.register_buffer("bounds", torch.tensor([-1.0, 1.0, -1.0, 1.0]))

    def prepare_targets(self, train, others) -> None:
        """Fit DMP parameters to every demonstration and set the scaling bounds from train's."""
        train_raw = self.fit_targets(train.trajectory)
        self.set_bounds(train_raw)
        train.dmp_target = self.scale(train_raw)
        for split in others:
            split.dmp_target = self.scale(self.fit_targets(split.trajectory))

    def fit_targets(self, trajectories: torch.Tensor) -> torch.Tensor:
        """Unscaled ``(E, 2 + 2N)`` parameters ``(g, w)`` fitted to normalised demonstrations."""
        c = self.config
        params = fit(trajectories.double(), c.n_basis, method="forcing", alpha_z=c.alpha_z,
                     alpha_x=c.alpha_x, tau=c.tau, kernel=c.kernel, ridge=c.fit_ridge,
                     scale_forcing=False)
        return torch.cat([params.g, params.w.flatten(1)], 1).float()

    def set_bounds(self, targets: torch.Tensor) -> None:
        """Each group's robust range over the training targets ``(E, 2 + 2N)``."""
        q = self.config.bound_quantile
        g, w = targets[:, :2].double().flatten(), targets[:, 2:].double().flatten()
        self.bounds.copy_(torch.stack([g.quantile(q), g.quantile(1 - q),
                                       w.quantile(q), w.quantile(1 - q)]).float())

    def _scale_pairs(self):
        low = torch.cat([self.bounds[0].expand(2), self.bounds[2].expand(2 * self.config.n_basis)])
        high = torch.cat([self.bounds[1].expand(2), self.bounds[3].expand(2 * self.config.n_basis)])
        return low, (high - low).clamp_min(1e-12)

    def scale(self, params: torch.Tensor) -> torch.Tensor:
        """Unscaled ``(B, 2 + 2N)`` -> [-1, 1] per group (clipped)."""
        low, span = self._scale_pairs()
        return (2 * (params - low) / span - 1).clamp(-1.0, 1.0)

    def unscale(self, scaled: torch.Tensor) -> torch.Tensor:
        """[-1, 1] per group -> unscaled parameters."""
        low, span = self._scale_pairs()
        return (scaled + 1) / 2 * span + low

    def forward(self, image: torch.Tensor, y0: torch.Tensor) -> torch.Tensor:  # noqa: D102
        params = self.unscale(self.features(image))
        g = params[:, :2]
        w = params[:, 2:].view(len(image), 2, self.config.n_basis)
        return self.dmp(w, g, y0)

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """MSE in the scaled parameter space against ``batch["dmp_target"]`` (scaled)."""
        loss = torch.mean((self.features(batch["image"]) - batch["dmp_target"]) ** 2)
        return loss, {"parameter_mse": float(loss.detach())}
