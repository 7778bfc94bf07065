"""The DMP as a ``torch.nn.Module``: the differentiable integrator inside NDP models.

Notation as in :mod:`ndp_il.dmp.rollout`: ``w (B, D, N)``, ``g, y0, dy0 (B, D)``, ``T`` steps,
``alpha_z``, ``beta_z = alpha_z / 4``, ``alpha_x``, ``tau``.

Modes (the paper's ablations, section 5.2.1):

- ``full``: the network predicts ``w`` and ``g``;
- ``only_g``: ``w = 0``; the DMP is a critically damped spring to ``g``;
- ``learned_alpha``: ``alpha_z`` is learned too (a module parameter, or a per-sample tensor the
  network predicts), clamped to ``alpha_bounds``, ``beta_z = alpha_z / 4``. The system is then no
  longer linear in the parameters and the reference Euler loop is used.

In the linear modes the impulse responses of the closed form live in a non-persistent buffer,
so ``.to(device, dtype)`` moves them with the module and they never enter a ``state_dict``.
"""

from __future__ import annotations

import torch
from torch import nn

from ndp_il.dmp.basis import check_kernel
from ndp_il.dmp.rollout import (
    DMPTrajectory,
    check_inputs,
    impulse_responses,
    reference_rollout,
    resolve_method,
    superpose,
)

MODES: tuple[str, ...] = ("full", "only_g", "learned_alpha")


class DMPLayer(nn.Module):
    """Differentiable discrete-DMP integrator.

    Args:
        n_basis: number of basis functions ``N``.
        n_steps: Euler steps ``T``; outputs have ``T + 1`` states.
        alpha_z: stiffness (initial value in ``learned_alpha`` mode).
        alpha_x: phase decay.
        tau: temporal scale.
        kernel: basis kernel name.
        mode: ``full``, ``only_g`` or ``learned_alpha``.
        method: ``auto``, ``fast`` or ``reference`` (``learned_alpha`` always uses the loop).
        alpha_bounds: clamp range of a learned ``alpha_z``.
        scale_forcing: multiply the forcing term by ``(g - y0)`` (the paper); ``False`` for
            weights of the unscaled forcing term (Pahic et al.).
    """

    def __init__(self, n_basis: int, n_steps: int = 300, *, alpha_z: float = 25.0,
                 alpha_x: float = 1.0, tau: float = 1.0, kernel: str = "gaussian",
                 mode: str = "full", method: str = "auto",
                 alpha_bounds: tuple[float, float] = (0.5, 30.0), scale_forcing: bool = True):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"unknown DMP mode {mode!r}; choose one of {', '.join(MODES)}")
        check_kernel(kernel)
        self.n_basis, self.n_steps, self.mode = n_basis, n_steps, mode
        self.alpha_x, self.tau, self.kernel = alpha_x, tau, kernel
        self.alpha_bounds = alpha_bounds
        self.scale_forcing = scale_forcing
        if mode == "learned_alpha":
            self.method = resolve_method("reference" if method == "auto" else method, None)
            if self.method == "fast":
                raise ValueError("mode='learned_alpha' cannot use method='fast'")
            self.alpha_z = nn.Parameter(torch.tensor(float(alpha_z)))
            self.responses = None
        else:
            self.method = resolve_method(method, alpha_z)
            self.alpha_z = float(alpha_z)
            k = self._exact_responses(torch.get_default_dtype(), None)
            self.register_buffer("responses", k, persistent=False)

    def _exact_responses(self, dtype: torch.dtype, device) -> torch.Tensor:
        """Impulse responses rounded once from float64 to ``dtype`` (never float32 -> float64)."""
        return impulse_responses(self.n_steps, self.n_basis, alpha_z=self.alpha_z,
                                 alpha_x=self.alpha_x, tau=self.tau, kernel=self.kernel,
                                 dtype=dtype, device=device).clone()

    def _apply(self, fn, recurse=True):
        """Move/cast like any module, then refresh the responses exactly in the new dtype."""
        super()._apply(fn, recurse)
        if self.responses is not None:
            self.responses = self._exact_responses(self.responses.dtype, self.responses.device)
        return self

    def extra_repr(self) -> str:  # noqa: D102
        return (f"n_basis={self.n_basis}, n_steps={self.n_steps}, mode={self.mode}, "
                f"kernel={self.kernel}, method={self.method}")

    def _prepare(self, w, g, y0, dy0, alpha_z):
        """Validate inputs; return ``(w, dy0, alpha_z)`` ready for integration."""
        if self.mode == "only_g":
            w = g.new_zeros((*g.shape, self.n_basis))
        elif w is None:
            raise ValueError("w is required unless mode='only_g'")
        if w.shape[-1] != self.n_basis:
            raise ValueError(f"w has {w.shape[-1]} basis weights, the layer expects {self.n_basis}")
        dy0 = check_inputs(w, g, y0, dy0)
        if self.mode != "learned_alpha":
            if alpha_z is not None:
                raise ValueError("alpha_z can only be passed in mode='learned_alpha'")
            return w, dy0, self.alpha_z
        raw = self.alpha_z if alpha_z is None else alpha_z
        return w, dy0, raw.clamp(*self.alpha_bounds)

    def _integrate(self, rows: int, w, g, y0, dy0, alpha_z) -> DMPTrajectory | torch.Tensor:
        w, dy0, stiffness = self._prepare(w, g, y0, dy0, alpha_z)
        if self.method == "fast":
            k = self.responses if self.responses.dtype == w.dtype else \
                self._exact_responses(w.dtype, w.device)
            k = k[:rows]
            stacked = superpose(k.reshape(-1, k.shape[-1]), w, g, y0, dy0, self.scale_forcing)
            return stacked.split(self.n_steps + 1, dim=1)
        traj = reference_rollout(w, g, y0, dy0, n_steps=self.n_steps, alpha_z=stiffness,
                                 alpha_x=self.alpha_x, tau=self.tau, kernel=self.kernel,
                                 scale_forcing=self.scale_forcing)
        return traj[:rows]

    def states(self, w: torch.Tensor | None, g: torch.Tensor, y0: torch.Tensor,
               dy0: torch.Tensor | None = None,
               alpha_z: torch.Tensor | None = None) -> DMPTrajectory:
        """Positions, velocities and accelerations, each ``(B, T + 1, D)``.

        ``w`` is ignored (may be ``None``) in ``only_g`` mode. ``alpha_z`` (learned mode only)
        overrides the module's parameter with per-sample values broadcastable to ``(B, D)``.
        """
        return DMPTrajectory(*self._integrate(3, w, g, y0, dy0, alpha_z))

    def forward(self, w: torch.Tensor | None, g: torch.Tensor, y0: torch.Tensor,
                dy0: torch.Tensor | None = None,
                alpha_z: torch.Tensor | None = None) -> torch.Tensor:
        """Positions ``(B, T + 1, D)``; see :meth:`states` for the arguments."""
        return self._integrate(1, w, g, y0, dy0, alpha_z)[0]
