"""``--policy.type=ndp``: the config of NDP as a LeRobot policy (lerobot 0.4.4 plugin).

Notation as in :mod:`ndp_il.models.ndp_policy`: ``k`` actions per plan (NDP replans every
``k`` steps), ``m`` Euler steps of the DMP per plan, ``N`` basis functions (``n_basis``),
``alpha_z`` / ``alpha_x`` / ``tau`` the DMP constants, ``w_scale`` the scale of the forcing
weights ``w``; ``y`` the DMP state: ``task`` (the task's own stepped targets and command, for
an ``ndp-il collect`` dataset), ``action`` (``y = a``, absolute actions: any LeRobot dataset),
``auto`` (``task`` where the dataset names one of the tasks). ``task`` is filled in from the
dataset when the policy is made and saved with the config, so a checkpoint knows its ``y``.

Decisions:

- The dataset feeds the previous two actions with every sample (``action_delta_indices`` =
  ``-2, -1, 0 .. k-1``): the DMP of a plan starts at the robot's ``(y, dy)``, which need
  ``a_{t-1}`` and ``a_{t-2}`` (padding before an episode's start is masked, as ndp-il's
  data module does).
- Normalisation (the processors, :mod:`ndp_il.lerobot.processor_ndp`): with ``y = a``,
  LeRobot's mean / std of the state, environment state and action, so the DMP runs in
  normalised actions; with the task's ``y`` the state and action pass unnormalised (the DMP
  starts from the raw joint or hand targets in ``s``) and the network normalises its own
  input with the dataset's statistics, which it keeps in its weights. Camera frames pass as
  LeRobot gives them (float in [0, 1]).
- Bad settings raise :class:`~ndp_il.core.errors.NdpError`, which the plugin prints as one
  line in the ``lerobot-*`` programs (:mod:`ndp_il.lerobot.env`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamConfig

from ndp_il.core.config import MAX_BASIS, MAX_STEPS
from ndp_il.core.errors import NdpError
from ndp_il.dmp.basis import KERNELS
from ndp_il.envs.policy_spec import Y_CHOICES

STATE_KEY = "observation.state"
ENVIRONMENT_KEY = "observation.environment_state"
ACTION_KEY = "action"
HISTORY = 2
"""Previous actions fed with each sample: ``a_{t-2}``, ``a_{t-1}``."""


def _normalisation(y: str) -> dict[str, NormalizationMode]:
    mode = NormalizationMode.MEAN_STD if y == "action" else NormalizationMode.IDENTITY
    return {"VISUAL": NormalizationMode.IDENTITY, "STATE": mode, "ENV": mode, "ACTION": mode}


@PreTrainedConfig.register_subclass("ndp")
@dataclass
class NDPConfig(PreTrainedConfig):
    """Options of ``--policy.type=ndp`` (see the module docstring)."""

    n_obs_steps: int = 1
    k: int = 5
    m: int | None = None
    n_basis: int = 5
    alpha_z: float = 25.0
    alpha_x: float = 1.0
    tau: float = 1.0
    kernel: str = "gaussian"
    w_scale: float = 50.0
    hidden: int = 256
    layers: int = 2
    y: str = "auto"
    task: str | None = None
    gripper: str = "auto"
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 0.0
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: _normalisation("action"))

    def __post_init__(self) -> None:
        super().__post_init__()
        problems = []
        if self.n_obs_steps != 1:
            problems.append(f"n_obs_steps must be 1 (NDP plans from one observation), "
                            f"got {self.n_obs_steps}")
        if not 1 <= self.k <= MAX_STEPS:
            problems.append(f"k must be in 1..{MAX_STEPS}, got {self.k}")
        if self.m is not None and not self.k <= self.m <= MAX_STEPS:
            problems.append(f"m must be in k..{MAX_STEPS}, got {self.m}")
        if not 1 <= self.n_basis <= MAX_BASIS:
            problems.append(f"n_basis must be in 1..{MAX_BASIS}, got {self.n_basis}")
        if self.kernel not in KERNELS:
            problems.append(f"kernel must be one of {', '.join(KERNELS)}, got {self.kernel!r}")
        if self.y not in Y_CHOICES:
            problems.append(f"y must be one of {', '.join(Y_CHOICES)}, got {self.y!r}")
        if min(self.alpha_z, self.alpha_x, self.tau, self.w_scale) <= 0 or \
                min(self.hidden, self.layers) < 1:
            problems.append("alpha_z, alpha_x, tau, w_scale must be > 0, hidden and layers >= 1")
        if problems:
            raise NdpError("NDPConfig: " + "; ".join(problems))

    def resolve_y(self, y: str, task: str | None) -> None:
        """Fix ``y`` and ``task`` (when the policy is made) and the normalisation they imply."""
        self.y, self.task = y, task
        self.normalization_mapping = _normalisation(y)

    @property
    def observation_delta_indices(self) -> None:  # noqa: D102 - LeRobot's
        return None

    @property
    def action_delta_indices(self) -> list[int]:  # noqa: D102 - LeRobot's
        return list(range(-HISTORY, self.k))

    @property
    def reward_delta_indices(self) -> None:  # noqa: D102 - LeRobot's
        return None

    def get_optimizer_preset(self) -> AdamConfig:  # noqa: D102 - LeRobot's
        return AdamConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:  # noqa: D102 - LeRobot's
        return None

    def validate_features(self) -> None:
        """NDP needs ``observation.state`` and ``action``; at most one camera."""
        if self.robot_state_feature is None:
            raise NdpError(f"NDP needs {STATE_KEY} among the input features")
        if self.action_feature is None:
            raise NdpError(f"NDP needs {ACTION_KEY} among the output features")
        if len(self.image_features) > 1:
            raise NdpError(f"NDP reads one camera; the features have "
                             f"{', '.join(self.image_features)}")
