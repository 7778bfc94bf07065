"""Integration of a batch of discrete DMPs: the Euler loop and its closed form.

Notation (paper section 2, ``REFERENCE.md`` section 1). Per sample ``b`` and output dimension
``d`` one 1-D DMP with state ``(y, z)``, ``z = tau * dy``, goal ``g``, start ``y0``, basis weights
``w`` (``N`` of them), sharing the phase ``x``. Constants: ``alpha_z`` (default 25),
``beta_z = alpha_z / 4``, ``alpha_x`` (1), ``tau`` (1), ``T`` steps of ``dt = tau / T``.
One Euler step, phase first, ``y`` advanced with the old ``z``::

    x   <- x - alpha_x * x * dt / tau
    psi  = kernel(x - c)
    f    = (sum_i psi_i w_i / sum_i psi_i) * x * (g - y0)
    dz   = (alpha_z * (beta_z * (g - y) - z) + f) / tau
    y   <- y + (z / tau) * dt ;  z <- z + dz * dt

Start ``y = y0``, ``z = tau * dy0``, ``x = 1``. Outputs have ``T + 1`` states, state 0 = ``y0``.
Velocities are ``dy_t = z_t / tau``; accelerations ``ddy_t = dz / tau`` of the step that led to
state ``t`` (``ddy_0 = 0``), so that ``dy_t = dy_{t-1} + ddy_t dt``.

Shapes: ``w (B, D, N)``, ``g, y0, dy0 (B, D)``; trajectories ``(B, T + 1, D)``.

Two implementations behind :func:`rollout` / :func:`rollout_states`:

- ``reference``: the Euler loop above, literally; the executable specification. It also takes a
  tensor ``alpha_z`` (learned stiffness), which makes the system non-linear in the parameters.
- ``fast``: with ``alpha_z, beta_z, tau, dt`` fixed the rollout is linear in the features
  ``u = (y0, dy0, g, (g - y0) * w_1, ..., (g - y0) * w_N)``. The impulse response of every
  feature (:func:`impulse_responses`, float64, cached) turns the whole trajectory into one
  matrix product ``u @ H.T`` (:func:`superpose`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch

from ndp_il.dmp.basis import activations, centres, check_kernel, forcing_basis, widths

METHODS: tuple[str, ...] = ("auto", "reference", "fast")


def euler_factor(alpha_z: float, n_steps: int) -> float:
    """What one Euler step multiplies the unforced error ``(y - g, z)`` by: ``1 - alpha_z / (2 T)``.

    With ``beta_z = alpha_z / 4`` the step's matrix ``[[1, dt / tau], [-alpha_z beta_z dt / tau,
    1 - alpha_z dt / tau]]`` has the double eigenvalue ``1 - alpha_z dt / (2 tau)``, and
    ``dt = tau / T`` makes it independent of ``tau``. The integration diverges unless
    ``|factor| < 1``, i.e. ``T > alpha_z / 4``, and its sign flips every step (the discrete
    system rings though the continuous one is critically damped) unless ``T > alpha_z / 2``.
    """
    return 1.0 - alpha_z / (2.0 * n_steps)


def is_euler_stable(alpha_z: float, n_steps: int) -> bool:
    """True when ``n_steps`` Euler steps of ``alpha_z`` (``beta_z = alpha_z / 4``) converge."""
    return abs(euler_factor(alpha_z, n_steps)) < 1.0
N_STATE_FEATURES = 3  # y0, dy0, g come before the N weight features in ``u``


class DMPTrajectory(NamedTuple):
    """Positions ``y``, velocities ``dy`` and accelerations ``ddy``, each ``(B, T', D)``."""

    y: torch.Tensor
    dy: torch.Tensor
    ddy: torch.Tensor


def _is_fixed(value) -> bool:
    """True when ``value`` is a plain number (so the rollout is linear in the parameters)."""
    return value is None or isinstance(value, (int, float))


def resolve_method(method: str, alpha_z, beta_z=None) -> str:
    """Map ``method`` to ``"reference"`` or ``"fast"``; ``auto`` picks fast when valid."""
    if method not in METHODS:
        raise ValueError(f"unknown DMP method {method!r}; choose one of {', '.join(METHODS)}")
    fixed = _is_fixed(alpha_z) and _is_fixed(beta_z)
    if method == "auto":
        return "fast" if fixed else "reference"
    if method == "fast" and not fixed:
        raise ValueError("method='fast' needs constant alpha_z/beta_z; use 'reference' or 'auto'")
    return method


def check_inputs(w: torch.Tensor, g: torch.Tensor, y0: torch.Tensor, dy0: torch.Tensor | None):
    """Validate shapes ``w (B, D, N)``, ``g, y0, dy0 (B, D)``; return ``dy0`` (zeros if None)."""
    if w.dim() != 3:
        raise ValueError(f"w must have shape (B, D, N), got {tuple(w.shape)}")
    batch_dims = tuple(w.shape[:2])
    for name, value in (("g", g), ("y0", y0), ("dy0", dy0)):
        if value is not None and tuple(value.shape) != batch_dims:
            raise ValueError(
                f"{name} must have shape (B, D) = {batch_dims} to match w, got {tuple(value.shape)}"
            )
    if dy0 is None:
        dy0 = torch.zeros_like(y0)
    return dy0


def reference_rollout(w, g, y0, dy0=None, *, n_steps: int = 300, alpha_z=25.0, beta_z=None,
                      alpha_x: float = 1.0, tau: float = 1.0, kernel: str = "gaussian",
                      scale_forcing: bool = True) -> DMPTrajectory:
    """Integrate the DMPs with the explicit Euler loop (the specification).

    Args:
        w: basis weights ``(B, D, N)``.
        g: absolute goals ``(B, D)``.
        y0: start positions ``(B, D)``.
        dy0: start velocities ``(B, D)``; ``None`` means zero.
        n_steps: number of Euler steps ``T``; ``dt = tau / T``.
        alpha_z: stiffness; a float or a tensor broadcastable to ``(B, D)`` (learned).
        beta_z: damping ratio term; ``None`` means ``alpha_z / 4`` (critical damping).
        alpha_x: phase decay.
        tau: temporal scale.
        kernel: basis kernel name, see :mod:`ndp_il.dmp.basis`.
        scale_forcing: multiply the forcing term by ``(g - y0)`` (the paper); ``False`` drops
            the factor (Pahic et al.'s weights).

    Returns:
        :class:`DMPTrajectory` with ``T + 1`` states.
    """
    check_kernel(kernel)
    dy0 = check_inputs(w, g, y0, dy0)
    if beta_z is None:
        beta_z = alpha_z / 4.0
    n_basis = w.shape[-1]
    c = centres(n_basis, alpha_x, dtype=w.dtype, device=w.device)
    h = widths(n_basis, alpha_x, dtype=w.dtype, device=w.device)
    dt = tau / n_steps

    x = torch.ones((), dtype=w.dtype, device=w.device)
    amplitude = (g - y0) if scale_forcing else torch.ones_like(g)
    y, z = y0, tau * dy0
    ys, dys, ddys = [y], [dy0], [torch.zeros_like(y0)]
    for _ in range(n_steps):
        x = x - alpha_x * x * dt / tau
        psi = activations(x, c, h, kernel)
        f = (w * psi).sum(-1) / psi.sum() * x * amplitude
        dz = (alpha_z * (beta_z * (g - y) - z) + f) / tau
        y, z = y + (z / tau) * dt, z + dz * dt
        ys.append(y)
        dys.append(z / tau)
        ddys.append(dz / tau)
    return DMPTrajectory(torch.stack(ys, 1), torch.stack(dys, 1), torch.stack(ddys, 1))


@functools.lru_cache(maxsize=32)
def _impulse_responses_float64(n_steps: int, n_basis: int, alpha_z: float, beta_z: float,
                               alpha_x: float, tau: float, kernel: str) -> torch.Tensor:
    """Impulse responses in float64 on the CPU, shape ``(3, T + 1, N + 3)``; see below."""
    with torch.inference_mode(False), torch.no_grad():  # cached: never an inference tensor
        return _euler_responses(n_steps, n_basis, alpha_z, beta_z, alpha_x, tau, kernel)


def _euler_responses(n_steps: int, n_basis: int, alpha_z: float, beta_z: float,
                     alpha_x: float, tau: float, kernel: str) -> torch.Tensor:
    n_feat = N_STATE_FEATURES + n_basis
    dt = tau / n_steps
    phi = forcing_basis(n_steps, n_basis, alpha_x=alpha_x, tau=tau, kernel=kernel)
    eye = torch.eye(n_feat, dtype=torch.float64)
    e_y0, e_dy0, e_g = eye[0], eye[1], eye[2]
    y, z = e_y0, tau * e_dy0
    out = torch.zeros((3, n_steps + 1, n_feat), dtype=torch.float64)
    out[0, 0], out[1, 0] = y, z / tau
    for t in range(1, n_steps + 1):
        f = torch.cat([torch.zeros(N_STATE_FEATURES, dtype=torch.float64), phi[t]])
        dz = (alpha_z * (beta_z * (e_g - y) - z) + f) / tau
        y, z = y + (z / tau) * dt, z + dz * dt
        out[0, t], out[1, t], out[2, t] = y, z / tau, dz / tau
    return out


@functools.lru_cache(maxsize=64)
def impulse_responses(n_steps: int, n_basis: int, *, alpha_z: float = 25.0, beta_z=None,
                      alpha_x: float = 1.0, tau: float = 1.0, kernel: str = "gaussian",
                      dtype: torch.dtype = torch.float64, device=None) -> torch.Tensor:
    """Response of ``(y, dy, ddy)`` to each feature of ``u``, shape ``(3, T + 1, N + 3)``.

    ``H[0] @ u`` is the position trajectory of one DMP with features
    ``u = (y0, dy0, g, (g - y0) * w)``; ``H[1]`` and ``H[2]`` give velocities and accelerations.
    Computed once per configuration in float64 (by the same Euler recursion, applied to the unit
    vectors of feature space) and cached per dtype and device. Entries smaller than
    ``tiny / eps`` of ``dtype`` (the decayed tails of early responses; the responses peak at 1)
    are set to zero: they add nothing a sum in ``dtype`` can hold, and they are, or multiply
    into, subnormal numbers, which slow CPU matrix products several-fold.

    The cached tensors are made outside inference mode even when the first call comes from
    inside it (a LeRobot ``select_action`` runs under ``torch.inference_mode()``): an inference
    tensor could not be saved for the backward pass of a later training step.
    """
    check_kernel(kernel)
    beta = alpha_z / 4.0 if beta_z is None else beta_z
    with torch.inference_mode(False), torch.no_grad():
        base = _impulse_responses_float64(int(n_steps), int(n_basis), float(alpha_z),
                                          float(beta), float(alpha_x), float(tau), kernel)
        return drop_negligible(base.to(dtype=dtype), dtype).to(device=device)


def negligible_magnitude(dtype: torch.dtype) -> float:
    """``tiny / eps`` of a float dtype: 2**-103 for float32, about 1e-292 for float64."""
    info = torch.finfo(dtype)
    return info.tiny / info.eps


def drop_negligible(values: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``values`` with the entries below :func:`negligible_magnitude` set to zero."""
    if not dtype.is_floating_point:
        return values
    small = values.abs() < negligible_magnitude(dtype)
    return torch.where(small, torch.zeros((), dtype=values.dtype), values)


def features(w, g, y0, dy0, scale_forcing: bool = True):
    """The feature vector ``u = (y0, dy0, g, (g - y0) * w)`` of every DMP, ``(B, D, N + 3)``.

    With ``scale_forcing=False`` the last block is ``w`` itself: the forcing term is then
    ``f = (sum psi w / sum psi) x``, without the ``(g - y0)`` factor (the formulation whose
    weights Pahic et al. regress).
    """
    v = (g - y0)[..., None] * w if scale_forcing else w
    return torch.cat([y0[..., None], dy0[..., None], g[..., None], v], -1)


class _Superpose(torch.autograd.Function):
    """``features(w, g, y0, dy0) @ responses.T`` as one autograd node with a hand-written backward.

    With the chain rule through ``u``: ``dL/du = dL/dy @ H``, then ``dL/dw = dL/dv (g - y0)``,
    ``dL/dg = dL/du_g + sum_i dL/dv_i w_i``, ``dL/dy0 = dL/du_y0 - sum_i dL/dv_i w_i``,
    ``dL/ddy0 = dL/du_dy0``. One node instead of seven keeps the closed form near the cost of a
    bare matrix product for small batches. The backward is itself made of differentiable ops.
    """

    @staticmethod
    def forward(ctx, w, g, y0, dy0, responses, scale_forcing):  # noqa: D102
        u = features(w, g, y0, dy0, scale_forcing)
        ctx.scale_forcing = scale_forcing
        ctx.save_for_backward(w, g - y0, u, responses)
        return (u @ responses.T).transpose(1, 2)

    @staticmethod
    def backward(ctx, grad):  # noqa: D102
        w, scale, u, responses = ctx.saved_tensors
        batch, _, dims = grad.shape
        # one (B * D, S) @ (S, N + 3) product; a batched product of B small ones is far slower
        grad_u = (grad.transpose(1, 2).reshape(batch * dims, -1) @ responses).view_as(u)
        grad_v = grad_u[..., N_STATE_FEATURES:]
        grad_responses = None
        if ctx.needs_input_grad[4]:
            grad_responses = torch.einsum("bsd,bdf->sf", grad, u)
        if not ctx.scale_forcing:
            return grad_v, grad_u[..., 2], grad_u[..., 0], grad_u[..., 1], grad_responses, None
        through_scale = (grad_v * w).sum(-1)
        return (grad_v * scale[..., None], grad_u[..., 2] + through_scale,
                grad_u[..., 0] - through_scale, grad_u[..., 1], grad_responses, None)


def superpose(responses: torch.Tensor, w, g, y0, dy0, scale_forcing: bool = True) -> torch.Tensor:
    """Trajectories ``(B, S, D)`` as one matrix product of features and impulse responses.

    Args:
        responses: ``(S, N + 3)`` rows of :func:`impulse_responses`: the ``T + 1`` positions,
            velocities or accelerations, or any stack or subset of them.
        w, g, y0, dy0: as in :func:`rollout`; ``dy0`` must be given.
        scale_forcing: multiply the forcing term by ``(g - y0)`` (the paper's DMP); see
            :func:`features`.

    Returns:
        ``(B, S, D)``, a transposed view of a ``(B, D, S)`` product.
    """
    return _Superpose.apply(w, g, y0, dy0, responses, scale_forcing)


def fast_rollout(w, g, y0, dy0=None, *, n_steps: int = 300, alpha_z: float = 25.0, beta_z=None,
                 alpha_x: float = 1.0, tau: float = 1.0, kernel: str = "gaussian",
                 states: bool = False, scale_forcing: bool = True):
    """Closed-form rollout; positions ``(B, T + 1, D)``, or a :class:`DMPTrajectory`."""
    dy0 = check_inputs(w, g, y0, dy0)
    k = impulse_responses(n_steps, w.shape[-1], alpha_z=alpha_z, beta_z=beta_z, alpha_x=alpha_x,
                          tau=tau, kernel=kernel, dtype=w.dtype, device=w.device)
    if not states:
        return superpose(k[0], w, g, y0, dy0, scale_forcing)
    stacked = superpose(k.reshape(-1, k.shape[-1]), w, g, y0, dy0, scale_forcing)
    return DMPTrajectory(*stacked.split(n_steps + 1, dim=1))


def rollout_states(w, g, y0, dy0=None, *, n_steps: int = 300, alpha_z=25.0, beta_z=None,
                   alpha_x: float = 1.0, tau: float = 1.0, kernel: str = "gaussian",
                   method: str = "auto", scale_forcing: bool = True) -> DMPTrajectory:
    """Like :func:`rollout` but returns positions, velocities and accelerations."""
    kwargs = dict(n_steps=n_steps, alpha_z=alpha_z, beta_z=beta_z, alpha_x=alpha_x, tau=tau,
                  kernel=kernel, scale_forcing=scale_forcing)
    if resolve_method(method, alpha_z, beta_z) == "fast":
        return fast_rollout(w, g, y0, dy0, states=True, **kwargs)
    return reference_rollout(w, g, y0, dy0, **kwargs)


def rollout(w, g, y0, dy0=None, *, n_steps: int = 300, alpha_z=25.0, alpha_x: float = 1.0,
            tau: float = 1.0, kernel: str = "gaussian", method: str = "auto",
            beta_z=None, scale_forcing: bool = True) -> torch.Tensor:
    """Integrate a batch of DMPs and return the positions.

    Args:
        w: basis weights ``(B, D, N)``; ``N`` is the number of basis functions.
        g: absolute goals ``(B, D)``.
        y0: start positions ``(B, D)``.
        dy0: start velocities ``(B, D)``; ``None`` means zero.
        n_steps: Euler steps ``T`` (``dt = tau / T``).
        alpha_z: stiffness (float), or a tensor broadcastable to ``(B, D)`` for a learned one.
        alpha_x: phase decay.
        tau: temporal scale.
        kernel: ``gaussian``, ``linear``, ``multiquadric``, ``inverse_quadric`` or
            ``inverse_multiquadric``.
        method: ``reference`` (Euler loop), ``fast`` (closed form) or ``auto`` (fast when
            ``alpha_z`` is a constant).
        beta_z: ``None`` means ``alpha_z / 4``.
        scale_forcing: ``True`` (the paper): ``f = (sum psi w / sum psi) x (g - y0)``;
            ``False``: ``f = (sum psi w / sum psi) x`` (no goal scaling).

    Returns:
        Positions ``(B, T + 1, D)``; state 0 equals ``y0``.
    """
    kwargs = dict(n_steps=n_steps, alpha_z=alpha_z, beta_z=beta_z, alpha_x=alpha_x, tau=tau,
                  kernel=kernel, scale_forcing=scale_forcing)
    if resolve_method(method, alpha_z, beta_z) == "fast":
        return fast_rollout(w, g, y0, dy0, **kwargs)
    return reference_rollout(w, g, y0, dy0, **kwargs).y


def substep_indices(m: int, k: int) -> list[int]:
    """Indices of ``k`` states equally sub-sampled from ``m`` integration steps (last = ``m``)."""
    if not 1 <= k <= m:
        raise ValueError(f"need 1 <= k <= m, got k={k}, m={m}")
    return [(j + 1) * m // k for j in range(k)]


def step_rollout(w, g, y, dy, *, m: int, k: int, alpha_z=25.0, alpha_x: float = 1.0,
                 tau: float = 1.0, kernel: str = "gaussian", method: str = "auto",
                 beta_z=None, scale_forcing: bool = True) -> DMPTrajectory:
    """One control segment of Algorithm 1: from the robot's ``(y, dy)`` integrate ``m`` steps.

    The DMP restarts at the robot's current state (``y0 = y``, ``dy0 = dy``, ``x = 1``), is
    integrated for ``m`` Euler steps of ``dt = tau / m``, and ``k <= m`` states are returned,
    equally sub-sampled (the last one is state ``m``; the current state 0 is not repeated).
    A policy applies them as its next ``k`` actions, then replans. ``scale_forcing`` as in
    :func:`rollout`.

    Returns:
        :class:`DMPTrajectory` of shape ``(B, k, D)`` each.
    """
    index = substep_indices(m, k)
    traj = rollout_states(w, g, y, dy, n_steps=m, alpha_z=alpha_z, beta_z=beta_z,
                          alpha_x=alpha_x, tau=tau, kernel=kernel, method=method,
                          scale_forcing=scale_forcing)
    return DMPTrajectory(*(part[:, index] for part in traj))
