"""Canonical phase and radial basis functions of a discrete DMP.

Notation (as in the paper and ``REFERENCE.md`` section 1):

- ``x``: the canonical phase, ``x_0 = 1`` and ``x_t = (1 - alpha_x * dt / tau) ** t``;
- ``c``: basis centres ``exp(-alpha_x * linspace(0, 1, N))`` (from 1 down to e^-1);
- ``h``: basis widths ``N ** 1.5 / c / alpha_x``, used as a precision;
- ``psi``: basis activations, ``psi_i = kernel(x - c_i)``;
- ``N``: number of basis functions, ``T``: number of Euler steps, ``dt = tau / T``.

Kernels (``r = x - c``, ``eps = sqrt(h)`` so that ``(eps r)^2 = h r^2``):

==========================  ==============================
``gaussian`` (default)      ``exp(-h r^2)``
``linear``                  ``eps |r|``
``multiquadric``            ``sqrt(1 + (eps r)^2)``
``inverse_quadric``         ``1 / (1 + (eps r)^2)``
``inverse_multiquadric``    ``1 / sqrt(1 + (eps r)^2)``
==========================  ==============================

Everything here is a pure function of its arguments.
"""

from __future__ import annotations

import torch

KERNELS: tuple[str, ...] = (
    "gaussian",
    "linear",
    "multiquadric",
    "inverse_quadric",
    "inverse_multiquadric",
)


def check_kernel(kernel: str) -> str:
    """Return ``kernel`` if it names a known basis kernel, else raise ``ValueError``."""
    if kernel not in KERNELS:
        raise ValueError(f"unknown DMP kernel {kernel!r}; choose one of {', '.join(KERNELS)}")
    return kernel


def centres(n_basis: int, alpha_x: float = 1.0, *, dtype=torch.float64, device=None):
    """Basis centres ``c_i = exp(-alpha_x * linspace(0, 1, N))``, shape ``(N,)``."""
    if n_basis < 1:
        raise ValueError(f"n_basis must be >= 1, got {n_basis}")
    grid = torch.linspace(0.0, 1.0, n_basis, dtype=dtype, device=device)
    return torch.exp(-alpha_x * grid)


def widths(n_basis: int, alpha_x: float = 1.0, *, dtype=torch.float64, device=None):
    """Basis precisions ``h_i = N ** 1.5 / c_i / alpha_x``, shape ``(N,)``."""
    return n_basis**1.5 / centres(n_basis, alpha_x, dtype=dtype, device=device) / alpha_x


def phase(n_steps: int, alpha_x: float = 1.0, tau: float = 1.0, *, dtype=torch.float64,
          device=None):
    """Canonical phase of every state, ``x_t = (1 - alpha_x dt / tau) ** t``, shape ``(T+1,)``.

    ``x`` is updated by the same Euler step the rollout uses, so state ``t`` sees ``x_t``.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    dt = tau / n_steps
    decay = 1.0 - alpha_x * dt / tau
    steps = torch.arange(n_steps + 1, dtype=dtype, device=device)
    return torch.as_tensor(decay, dtype=dtype, device=device) ** steps


def activations(x: torch.Tensor, c: torch.Tensor, h: torch.Tensor, kernel: str = "gaussian"):
    """Basis activations ``psi`` of phases ``x`` (shape ``(...,)``), shape ``(..., N)``."""
    r = x[..., None] - c
    if kernel == "gaussian":
        return torch.exp(-h * r**2)
    if kernel == "linear":
        return torch.sqrt(h) * r.abs()
    if kernel == "multiquadric":
        return torch.sqrt(1.0 + h * r**2)
    if kernel == "inverse_quadric":
        return 1.0 / (1.0 + h * r**2)
    if kernel == "inverse_multiquadric":
        return 1.0 / torch.sqrt(1.0 + h * r**2)
    check_kernel(kernel)
    raise AssertionError("unreachable")


def basis_activations(x: torch.Tensor, n_basis: int, *, alpha_x: float = 1.0,
                      kernel: str = "gaussian") -> torch.Tensor:
    """Activations ``psi (..., N)`` of the standard centres and widths at phases ``x (...,)``."""
    check_kernel(kernel)
    c = centres(n_basis, alpha_x, dtype=x.dtype, device=x.device)
    h = widths(n_basis, alpha_x, dtype=x.dtype, device=x.device)
    return activations(x, c, h, kernel)


def forcing_basis(n_steps: int, n_basis: int, *, alpha_x: float = 1.0, tau: float = 1.0,
                  kernel: str = "gaussian", dtype=torch.float64, device=None):
    """Normalised, phase-scaled regressors ``x_t psi_i(x_t) / sum_j psi_j(x_t)``.

    The forcing term of state ``t`` is ``f_t = (forcing_basis[t] @ w) * (g - y0)``.

    Returns:
        Tensor of shape ``(T+1, N)``; row 0 belongs to ``x_0 = 1`` and is never used by the
        rollout (the first Euler step already sees ``x_1``).
    """
    x = phase(n_steps, alpha_x, tau, dtype=dtype, device=device)
    psi = basis_activations(x, n_basis, alpha_x=alpha_x, kernel=kernel)
    return psi / psi.sum(-1, keepdim=True) * x[:, None]
