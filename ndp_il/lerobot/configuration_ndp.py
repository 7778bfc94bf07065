"""``--policy.type=ndp``: the config of NDP as a LeRobot policy (lerobot 0.4.4 plugin).

One configuration: the model's options are :class:`ndp_il.models.ndp_policy.NDPPolicyConfig`'s
own fields (names, types, defaults) and are checked by it, so ``--policy.k`` is
``ndp-il train --model-config k=...`` and the task's defaults apply in both (``k = None``: the
task's ``default_k``). Notation as there: ``k`` actions per plan (NDP replans every ``k``
steps), ``m`` Euler steps per plan, ``N`` basis functions (``n_basis``), ``alpha_z`` /
``alpha_x`` / ``tau`` the DMP constants, ``w_scale`` the scale of the forcing weights ``w``,
``y`` the DMP state (``task``, ``action``: ``y = a``, or ``auto``), ``inputs`` (``auto``: the
camera where the input features have one). The plugin adds LeRobot's own: ``task`` (filled in
from the dataset when the policy is made and saved with the config, so a checkpoint knows its
``y``), the optimiser preset and the normalisation mapping.

Decisions:

- The dataset feeds the previous two actions with every sample (``action_delta_indices`` =
  ``-2, -1, 0 .. K-1``): the DMP of a plan starts at the robot's ``(y, dy)``, which need
  ``a_{t-1}`` and ``a_{t-2}`` (padding before an episode's start is masked, as ndp-il's
  data module does). LeRobot asks for the indices before the dataset's task is known, so with
  ``k = None`` the window ``K`` is the largest default ``k`` of the registered tasks and of
  data of no task; the policy reads the first ``k`` once it knows them.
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

import dataclasses
import typing
from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamConfig

from ndp_il.core.errors import NdpError
from ndp_il.envs.observation_layout import ACTION_KEY, ENVIRONMENT_KEY, STATE_KEY
from ndp_il.models.ndp_policy import NDPPolicyConfig

__all__ = ["ACTION_KEY", "ENVIRONMENT_KEY", "HISTORY", "STATE_KEY", "NDPConfig"]

HISTORY = 2
"""Previous actions fed with each sample: ``a_{t-2}``, ``a_{t-1}``."""


def _normalisation(y: str) -> dict[str, NormalizationMode]:
    mode = NormalizationMode.MEAN_STD if y == "action" else NormalizationMode.IDENTITY
    return {"VISUAL": NormalizationMode.IDENTITY, "STATE": mode, "ENV": mode, "ACTION": mode}


def default_k_window() -> int:
    """The most actions a plan of unset ``k`` may need: the largest default ``k``."""
    from ndp_il.envs.policy_spec import FEATURE_DEFAULT_K
    from ndp_il.envs.registry import task_names, task_spec

    return max([FEATURE_DEFAULT_K, *(task_spec(name).default_k for name in task_names())])


MODEL_FIELDS = tuple(f.name for f in dataclasses.fields(NDPPolicyConfig))
"""The model's options, shared with ``ndp-il train`` (NDPPolicyConfig's fields)."""


@dataclass
class _PluginOptions(PreTrainedConfig):
    """LeRobot's side of ``--policy.type=ndp``: the options beside the model's."""

    n_obs_steps: int = 1
    task: str | None = None
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 0.0
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: _normalisation("action"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_obs_steps != 1:
            raise NdpError(f"NDPConfig: n_obs_steps must be 1 (NDP plans from one "
                           f"observation), got {self.n_obs_steps}")
        self.model_config()  # the model's checks, one line each

    def model_config(self) -> NDPPolicyConfig:
        """The model's configuration (its own checks refuse bad values in one line)."""
        return NDPPolicyConfig(**{name: getattr(self, name) for name in MODEL_FIELDS})

    def resolve(self, *, y: str, task: str | None, k: int, m: int) -> None:
        """Fix what the dataset decides (``y``, ``task``, ``k``, ``m``) and its normalisation."""
        self.y, self.task, self.k, self.m = y, task, k, m
        self.normalization_mapping = _normalisation(y)

    @property
    def observation_delta_indices(self) -> None:  # noqa: D102 - LeRobot's
        return None

    @property
    def action_delta_indices(self) -> list[int]:  # noqa: D102 - LeRobot's
        return list(range(-HISTORY, self.k if self.k is not None else default_k_window()))

    @property
    def reward_delta_indices(self) -> None:  # noqa: D102 - LeRobot's
        return None

    def get_optimizer_preset(self) -> AdamConfig:  # noqa: D102 - LeRobot's
        return AdamConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:  # noqa: D102 - LeRobot's
        return None

    def validate_features(self) -> None:
        """NDP needs ``observation.state`` and ``action`` (the rest: ``choose_features``)."""
        if self.robot_state_feature is None:
            raise NdpError(f"NDP needs {STATE_KEY} among the input features")
        if self.action_feature is None:
            raise NdpError(f"NDP needs {ACTION_KEY} among the output features")


def _model_fields() -> list[tuple[str, object, dataclasses.Field]]:
    hints = typing.get_type_hints(NDPPolicyConfig)
    return [(f.name, hints[f.name], field(default=f.default))
            for f in dataclasses.fields(NDPPolicyConfig)]


NDPConfig = dataclasses.make_dataclass("NDPConfig", _model_fields(), bases=(_PluginOptions,))
NDPConfig.__module__ = __name__
NDPConfig.__doc__ = ("Options of ``--policy.type=ndp``: NDPPolicyConfig's fields and LeRobot's "
                     "(see the module docstring).")
PreTrainedConfig.register_subclass("ndp")(NDPConfig)
