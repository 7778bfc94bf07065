"""Least-squares fitting of DMP parameters ``(w, g, y0)`` to demonstrations.

Notation as in :mod:`ndp_il.dmp.rollout`: a demonstration ``y`` of ``T + 1`` states, ``(B, T + 1,
D)``; fitted ``w (B, D, N)``, ``g, y0, dy0 (B, D)``; ``dt = tau / T``.

Two estimators:

- ``trajectory`` (default): the rollout is linear in ``(g, v = (g - y0) * w)`` once ``y0`` and
  ``dy0`` are fixed, ``y = K_y0 y0 + K_dy0 dy0 + K_g g + K_v v``, so ``(g, v)`` (or ``v`` alone
  with ``g`` fixed to the last point) is the ridge least-squares solution in trajectory space.
  Integrating the result reproduces the demonstration as closely as ``N`` basis functions can,
  exactly under the same Euler discretisation (a rollout of known parameters is recovered).
- ``forcing`` (Pahic et al. 2018, the CNN-DMP targets): ``y0`` the first point, ``g`` the last,
  ``dy, ddy`` by finite differences, ``f_target = tau^2 ddy - alpha_z (beta_z (g - y) - tau dy)``
  regressed on ``x psi / sum psi``, weights divided by ``(g - y0)``.

Both divide by ``g - y0`` to return ``w``; where ``|g - y0| < min_scale`` the division uses
``min_scale`` (with the sign of ``g - y0``), which bounds ``w`` for closed shapes such as a "0".
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ndp_il.dmp.basis import forcing_basis
from ndp_il.dmp.rollout import impulse_responses

FIT_METHODS: tuple[str, ...] = ("trajectory", "forcing")


class DMPParameters(NamedTuple):
    """Fitted parameters: ``w (B, D, N)``, ``g, y0, dy0 (B, D)``."""

    w: torch.Tensor
    g: torch.Tensor
    y0: torch.Tensor
    dy0: torch.Tensor


def _safe_scale(scale: torch.Tensor, min_scale: float) -> torch.Tensor:
    sign = torch.where(scale < 0, -1.0, 1.0).to(scale.dtype)
    return torch.where(scale.abs() < min_scale, sign * min_scale, scale)


def _ridge_solve(design: torch.Tensor, target: torch.Tensor, ridge: float) -> torch.Tensor:
    """Solve ``min ||design @ p - target||^2 + ridge s_max^2 ||p||^2`` per column of ``target``.

    Uses the SVD of ``design`` (never the squared normal equations: the DMP designs are very
    ill-conditioned); ``ridge = 0`` gives the minimum-norm least-squares solution.
    """
    u, s, vh = torch.linalg.svd(design, full_matrices=False)
    cutoff = s[0] * max(design.shape) * torch.finfo(s.dtype).eps
    gain = torch.where(s > cutoff, s / (s**2 + ridge * s[0] ** 2), torch.zeros_like(s))
    return vh.T @ (gain[:, None] * (u.T @ target))


def fit(y: torch.Tensor, n_basis: int, *, dy0: torch.Tensor | None = None,
        alpha_z: float = 25.0, alpha_x: float = 1.0, tau: float = 1.0,
        kernel: str = "gaussian", method: str = "trajectory", fit_goal: bool = True,
        ridge: float = 0.0, min_scale: float = 1e-3,
        scale_forcing: bool = True) -> DMPParameters:
    """Fit one DMP per sample and dimension to demonstrations.

    Args:
        y: demonstrations ``(B, T + 1, D)`` (or ``(T + 1, D)`` for one), ``T`` Euler steps.
        n_basis: number of basis functions ``N``.
        dy0: start velocities ``(B, D)``; ``None`` estimates them as ``(y_1 - y_0) / dt``.
        alpha_z, alpha_x, tau, kernel: the DMP the parameters are meant for.
        method: ``trajectory`` (least squares on the rolled-out positions) or ``forcing``
            (least squares on the finite-difference forcing term, Pahic et al.).
        fit_goal: ``trajectory`` only: fit ``g`` too; otherwise ``g`` is the last point.
        ridge: Tikhonov regularisation, relative to the largest squared singular value of the
            design; 0 gives the minimum-norm least-squares solution.
        min_scale: smallest ``|g - y0|`` divided by when turning ``(g - y0) w`` into ``w``.
        scale_forcing: ``False`` returns the weights of the unscaled forcing term
            ``f = (sum psi w / sum psi) x`` (no division by ``g - y0``), for
            ``superpose(..., scale_forcing=False)``.

    Returns:
        :class:`DMPParameters`, batched like ``y``.
    """
    if method not in FIT_METHODS:
        raise ValueError(f"unknown fit method {method!r}; choose one of {', '.join(FIT_METHODS)}")
    single = y.dim() == 2
    if single:
        y = y[None]
    if y.dim() != 3 or y.shape[1] < 3:
        raise ValueError(f"y must have shape (B, T + 1, D) with T >= 2, got {tuple(y.shape)}")
    n_steps = y.shape[1] - 1
    dt = tau / n_steps
    y0 = y[:, 0]
    if dy0 is None:
        dy0 = (y[:, 1] - y[:, 0]) / dt
    if method == "trajectory":
        params = _fit_trajectory(y, y0, dy0, n_basis, alpha_z, alpha_x, tau, kernel, fit_goal,
                                 ridge, min_scale if scale_forcing else None)
    else:
        params = _fit_forcing(y, y0, dy0, n_basis, alpha_z, alpha_x, tau, kernel, ridge,
                              min_scale if scale_forcing else None)
    if single:
        params = DMPParameters(*(p[0] for p in params))
    return params


def _fit_trajectory(y, y0, dy0, n_basis, alpha_z, alpha_x, tau, kernel, fit_goal, ridge,
                    min_scale) -> DMPParameters:
    n_steps = y.shape[1] - 1
    k = impulse_responses(n_steps, n_basis, alpha_z=alpha_z, alpha_x=alpha_x, tau=tau,
                          kernel=kernel, dtype=torch.float64, device=y.device)[0]
    y64, y0_64, dy0_64 = y.double(), y0.double(), dy0.double()
    # residual after the known start: (B, T + 1, D) -> rows are states 1..T
    free = y64 - k[:, 0, None] * y0_64[:, None] - k[:, 1, None] * dy0_64[:, None]
    if fit_goal:
        design = k[1:, 2:]  # columns: g, v_1..v_N
    else:
        g = y64[:, -1]
        free = free - k[:, 2, None] * g[:, None]
        design = k[1:, 3:]
    target = free[:, 1:].permute(1, 0, 2).reshape(n_steps, -1)  # (T, B * D)
    solution = _ridge_solve(design, target, ridge)
    # (P, B * D) -> (B, D, P)
    solution = solution.reshape(design.shape[1], y.shape[0], y.shape[2]).permute(1, 2, 0)
    if fit_goal:
        g, v = solution[..., 0], solution[..., 1:]
    else:
        v = solution
    w = v if min_scale is None else v / _safe_scale(g - y0_64, min_scale)[..., None]
    return DMPParameters(w.to(y.dtype), g.to(y.dtype), y0, dy0.to(y.dtype))


def _fit_forcing(y, y0, dy0, n_basis, alpha_z, alpha_x, tau, kernel, ridge,
                 min_scale) -> DMPParameters:
    n_steps = y.shape[1] - 1
    dt = tau / n_steps
    beta_z = alpha_z / 4.0
    y64 = y.double()
    g = y64[:, -1]
    dy = torch.gradient(y64, spacing=dt, dim=1)[0]
    ddy = torch.gradient(dy, spacing=dt, dim=1)[0]
    f_target = tau**2 * ddy - alpha_z * (beta_z * (g[:, None] - y64) - tau * dy)
    design = forcing_basis(n_steps, n_basis, alpha_x=alpha_x, tau=tau, kernel=kernel,
                           device=y.device)  # (T + 1, N)
    target = f_target.permute(1, 0, 2).reshape(n_steps + 1, -1)
    v = _ridge_solve(design, target, ridge)
    v = v.reshape(n_basis, y.shape[0], y.shape[2]).permute(1, 2, 0)
    w = v if min_scale is None else v / _safe_scale(g - y64[:, 0], min_scale)[..., None]
    return DMPParameters(w.to(y.dtype), g.to(y.dtype), y0, dy0.to(y.dtype))
