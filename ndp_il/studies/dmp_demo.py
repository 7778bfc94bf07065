"""A picture of what the DMP layer does: trajectories of random ``(w, g)`` and the basis.

Notation as in :mod:`ndp_il.dmp`: ``w (B, D, N)`` basis weights, ``g (B, D)`` goals, ``y0 (B, D)``
starts, ``x`` the phase, ``psi`` the basis activations, ``T`` steps.
"""

from __future__ import annotations

from pathlib import Path

import torch
from matplotlib.figure import Figure

from ndp_il.core.atomic import FILE, atomic_output
from ndp_il.dmp import basis_activations, forcing_basis, phase, rollout_states


def random_parameters(n: int, n_basis: int, generator: torch.Generator,
                      weight_scale: float = 200.0):
    """Random 2-D DMP parameters ``(w, g, y0)`` for ``n`` samples."""
    w = torch.randn(n, 2, n_basis, generator=generator, dtype=torch.float64) * weight_scale
    g = torch.rand(n, 2, generator=generator, dtype=torch.float64) * 2 - 1
    y0 = torch.zeros(n, 2, dtype=torch.float64)
    return w, g, y0


def plot_dmp_demo(out: str | Path, *, n: int = 6, n_basis: int = 30, n_steps: int = 300,
                  kernel: str = "gaussian", seed: int = 0, overwrite: bool = False) -> Path:
    """Roll out ``n`` random 2-D DMPs and write a PNG (paths, y over time, basis, forcing)."""
    gen = torch.Generator().manual_seed(seed)
    w, g, y0 = random_parameters(n, n_basis, gen)
    traj = rollout_states(w, g, y0, n_steps=n_steps, kernel=kernel)
    x = phase(n_steps)
    time = torch.linspace(0, 1, n_steps + 1)
    psi = basis_activations(x, n_basis, kernel=kernel)
    forcing = (forcing_basis(n_steps, n_basis, kernel=kernel) @ w[0].T) * (g[0] - y0[0])

    fig = Figure(figsize=(18, 4.2))
    axes = fig.subplots(1, 4)
    for i in range(n):
        line, = axes[0].plot(traj.y[i, :, 0], traj.y[i, :, 1], lw=1.5)
        axes[0].plot(*g[i], "x", color=line.get_color())
        axes[1].plot(time, traj.y[i, :, 0], color=line.get_color(), lw=1)
    axes[0].plot(0, 0, "ko", label="y0")
    axes[0].set(title=f"{n} random DMPs (x marks g)", xlabel="y[0]", ylabel="y[1]")
    axes[0].axis("equal")
    axes[0].legend(loc="best")
    axes[1].set(title="y[0] over time", xlabel="t / tau")
    axes[2].plot(time, psi)
    axes[2].set(title=f"{n_basis} {kernel} basis functions psi(x_t)", xlabel="t / tau")
    axes[3].plot(time[1:], forcing[1:, 0], label="f, dim 0")
    axes[3].plot(time[1:], forcing[1:, 1], label="f, dim 1")
    axes[3].set(title="forcing term of sample 0", xlabel="t / tau")
    axes[3].legend(loc="best")
    fig.tight_layout()
    with atomic_output(out, overwrite=overwrite, kind=FILE) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return Path(out)
