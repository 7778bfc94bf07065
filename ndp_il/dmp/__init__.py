"""The differentiable DMP layer: basis functions, rollouts, the nn.Module and fitting.

Notation everywhere: positions ``y``, start ``y0``, start velocity ``dy0``, goal ``g``, basis
weights ``w`` (``N`` per dimension), phase ``x``, temporal scale ``tau``, stiffness ``alpha_z``
(``beta_z = alpha_z / 4``), phase decay ``alpha_x``, ``T`` Euler steps of ``dt = tau / T``.
Shapes: ``w (B, D, N)``, ``g, y0, dy0 (B, D)``, trajectories ``(B, T + 1, D)``.
"""

from ndp_il.dmp.basis import KERNELS, basis_activations, centres, forcing_basis, phase, widths
from ndp_il.dmp.fit import DMPParameters, fit
from ndp_il.dmp.layer import MODES, DMPLayer
from ndp_il.dmp.rollout import (
    METHODS,
    DMPTrajectory,
    fast_rollout,
    impulse_responses,
    reference_rollout,
    rollout,
    rollout_states,
    step_rollout,
)

__all__ = [
    "KERNELS",
    "METHODS",
    "MODES",
    "DMPLayer",
    "DMPParameters",
    "DMPTrajectory",
    "basis_activations",
    "centres",
    "fast_rollout",
    "fit",
    "forcing_basis",
    "impulse_responses",
    "phase",
    "reference_rollout",
    "rollout",
    "rollout_states",
    "step_rollout",
    "widths",
]
