"""NDP for robots: ``s -> (g, w)`` of a DMP over the task's ``y``, replanned every ``k`` steps.

Notation as in :mod:`ndp_il.dmp` and :class:`ndp_il.envs.registry.DMPState`: ``u`` is ``y`` in
action units, ``du`` its velocity per control step. At a replan the DMP restarts from the
robot's ``(u, du)`` (Algorithm 1: ``y0 = u``, ``dy0 = du k / tau``, ``x = 1``),
:func:`ndp_il.dmp.step_rollout` integrates ``m`` Euler steps over ``tau`` (= ``k`` control steps)
and sub-samples ``k`` targets ``u_1 .. u_k``; the task's inverse controller
(:meth:`ndp_il.envs.registry.DMPState.actions`) turns them into the next ``k`` actions.

Decisions:

- Trained end to end on the DMP's *positions* against the commanded path of the demonstrated
  next ``k`` actions (``target="positions"``, masked MSE): the path the demonstrated actions
  command from ``u0`` (:meth:`~ndp_il.envs.registry.DMPState.path`), not the measured
  positions, because Meta-World's hand lags its mocap target. A path error at step ``j``
  carries every earlier step's error, so a drift the action loss spreads thin counts in full;
  the design study chose it on validation episodes over the loss on the actions themselves
  (docs/table1.md).
- Plans are blended as ACT blends action chunks (``ensemble=0.01``): a plan every step, each
  step's action the ``exp(-0.01 i)``-weighted mean of the plans covering it, with plans of at
  least :data:`ENSEMBLE_MIN_K` steps so several overlap (``k`` = 5 on tasks whose own ``k`` is
  1). Chosen with the positions loss on the same validation episodes: each helped where the
  other did not (Push, Pick against Throw) and together they had the best mean. ``ensemble =
  None`` replans every ``k`` steps, the paper's NDP.
- ``g = u0 + k * head_g`` and ``w = w_scale * k * head_w``: the goal is relative to the start
  (a segment moves at most ``k`` units), and the forcing term is not multiplied by
  ``(g - y0)`` (``scale_forcing=False``), which would vanish on segments whose start and goal
  nearly coincide (a hold, a grasp).
- The design choices studied on validation episodes (``tools/run_ndp_design.py``,
  docs/table1.md) are options: ``start`` (the DMP's start velocity: ``observed`` from the
  previous actions, ``zero``, or ``predicted`` by the network), ``goal`` (``relative`` to
  ``u0`` or ``absolute``), ``target`` (the loss on the next ``k`` ``actions`` or on the DMP's
  ``positions``, the commanded path of the demonstrated actions) and ``ensemble`` (ACT's
  temporal ensembling: replan every step and average the plans that cover a step, the
  oldest weighted ``exp(-ensemble * i)`` highest; None replans every ``k`` steps).
- ``k = None`` takes the task's default (:attr:`~ndp_il.envs.registry.TaskSpec.default_k`,
  chosen on validation seeds for plans every ``k`` steps; 5 for data of no task), at least
  :data:`ENSEMBLE_MIN_K` when ensembling (:func:`plan_length`);
- ``y``: the task's DMP state, or ``y = a`` for any LeRobot dataset
  (:mod:`ndp_il.envs.policy_spec`): then the targets and the loss are in normalised actions;
  ``m = None`` takes ``7 k`` (the paper's RL setting: k = 5 with 35 integration steps).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from ndp_il.core.config import MAX_BASIS, MAX_STEPS, StrictConfig, option
from ndp_il.core.errors import NdpError, OptionError
from ndp_il.dmp import step_rollout
from ndp_il.dmp.basis import KERNELS
from ndp_il.dmp.rollout import euler_factor, is_euler_stable
from ndp_il.models.registry import register_model
from ndp_il.models.robot_base import (
    GRIPPER_MODES,
    INPUTS,
    Y_CHOICES,
    RobotPolicy,
    masked_mse,
    policy_spec_of,
)

START_CHOICES = ("observed", "zero", "predicted")
"""The DMP's start velocity ``du``: from the previous actions, zero, or a network output."""
GOAL_CHOICES = ("relative", "absolute")
"""The goal ``g``: ``u0 + k * head_g`` (a segment's reach) or ``k * head_g`` itself."""
TARGET_CHOICES = ("actions", "positions")
ACT_ENSEMBLE = 0.01
"""Temporal ensembling's coefficient: ACT's default ``temporal_ensemble_coeff``."""
ENSEMBLE_MIN_K = 5
"""The shortest plan when ensembling, so that several plans cover each step."""
"""What the loss compares: the next ``k`` actions, or the DMP's path with theirs."""


@dataclass(frozen=True)
class NDPPolicyConfig(StrictConfig):
    """Options of the ``ndp`` robot policy."""

    hidden: int = option(256, low=1, high=4096)
    layers: int = option(2, low=1, high=16)
    k: int | None = option(None, low=1, high=MAX_STEPS)
    m: int | None = option(None, low=1, high=MAX_STEPS)
    n_basis: int = option(5, low=1, high=MAX_BASIS)
    alpha_z: float = option(25.0, low=0.0, low_open=True)
    alpha_x: float = option(1.0, low=0.0, low_open=True)
    tau: float = option(1.0, low=0.0, low_open=True)
    kernel: str = option("gaussian", choices=KERNELS)
    w_scale: float = option(50.0, low=0.0, low_open=True)
    inputs: str = option("auto", choices=INPUTS)
    gripper: str = option("auto", choices=GRIPPER_MODES)
    y: str = option("auto", choices=Y_CHOICES)
    start: str = option("observed", choices=START_CHOICES)
    goal: str = option("relative", choices=GOAL_CHOICES)
    target: str = option("positions", choices=TARGET_CHOICES)
    ensemble: float | None = option(ACT_ENSEMBLE, low=0.0)


def plan_length(config: NDPPolicyConfig, default_k: int) -> int:
    """The ``k`` in effect: the config's, else the task's, at least ENSEMBLE_MIN_K if ensembling."""
    if config.k is not None:
        return config.k
    return max(default_k, ENSEMBLE_MIN_K) if config.ensemble is not None else default_k


def integration_steps(config: NDPPolicyConfig, k: int) -> int:
    """The ``m`` in effect for plans of ``k`` steps: the config's, else ``7 k`` (capped)."""
    return config.m or min(7 * k, MAX_STEPS)


@register_model("ndp", "robot")
class NDPPolicy(RobotPolicy):
    """``s -> (g, w)`` -> ``k`` DMP targets -> ``k`` actions."""

    config_class = NDPPolicyConfig
    integrates_actions = True

    def __init__(self, config: NDPPolicyConfig, task: str | None = None, normalizer=None,
                 camera=None, *, spec=None, layout=None):
        spec = policy_spec_of(config, task, spec, layout, integrates_actions=True)
        k = plan_length(config, spec.default_k)
        m = integration_steps(config, k)
        if m < k:
            raise NdpError(f"NDPPolicyConfig.m must be >= k (one target per integration step "
                           f"at most), got m={m}, k={k}")
        if not is_euler_stable(config.alpha_z, m):
            raise OptionError(
                f"NDPPolicyConfig: m={m} Euler steps per plan diverge with alpha_z="
                f"{config.alpha_z:g} (each step multiplies the error by "
                f"{euler_factor(config.alpha_z, m):.2f}): m must exceed alpha_z / 4 = "
                f"{config.alpha_z / 4:g}")
        # the checkpoint records the k and m in effect, not "the default"
        super().__init__(dataclasses.replace(config, k=k, m=m), task, normalizer, camera,
                         spec=spec)
        self.k, self.m = k, m
        self.ensemble = config.ensemble
        dim = self.spec.y.dim
        extra = dim if config.start == "predicted" else 0  # the start velocity's head
        self.net = self.trunk(dim * (1 + config.n_basis) + extra)

    @property
    def chunk(self) -> int:  # noqa: D102
        return self.k

    def dmp_parameters(self, inputs: dict[str, torch.Tensor], u0: torch.Tensor):
        """``g (B, dim)``, ``w (B, dim, N)`` and the predicted ``du (B, dim)`` or None."""
        c, dim = self.config, self.spec.y.dim
        out = self.net(self.features(inputs))
        g = self.k * out[:, :dim] + (u0 if c.goal == "relative" else 0.0)
        end = dim * (1 + c.n_basis)
        w = (c.w_scale * self.k) * out[:, dim:end].view(len(u0), dim, c.n_basis)
        return g, w, (out[:, end:] if c.start == "predicted" else None)

    def targets(self, inputs: dict[str, torch.Tensor]):
        """``(u0, u_1..u_k)``: the DMP's start and its ``k`` sub-sampled targets ``(B, k, dim)``."""
        c = self.config
        u0, du = self.dmp_start(inputs)
        g, w, predicted = self.dmp_parameters(inputs, u0)
        if c.start == "zero":
            du = torch.zeros_like(du)
        elif predicted is not None:
            du = predicted
        traj = step_rollout(w, g, u0, du * (self.k / c.tau), m=self.m, k=self.k,
                            alpha_z=c.alpha_z, alpha_x=c.alpha_x, tau=c.tau, kernel=c.kernel,
                            scale_forcing=False)
        return u0, traj.y

    def predict_chunk(self, inputs):  # noqa: D102
        u0, path = self.targets(inputs)
        return self.spec.y.actions(u0, path)

    def loss(self, batch):
        """Masked MSE of the next ``k`` actions, or of the DMP's path with theirs."""
        demonstrated = self.to_units(batch["actions"])
        if self.config.target == "positions":
            u0, path = self.targets(batch)
            loss = masked_mse(path, self.spec.y.path(u0, demonstrated), batch["mask"])
            return loss, {"position_mse": float(loss.detach())}
        loss = masked_mse(self.predict_chunk(batch), demonstrated, batch["mask"])
        return loss, {"action_mse": float(loss.detach())}
