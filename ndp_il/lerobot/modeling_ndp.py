"""NDP as a LeRobot policy: a thin ``PreTrainedPolicy`` around ndp-il's own robot NDP.

Notation as in :mod:`ndp_il.models.ndp_policy`: ``s`` the observation (joined from
``observation.state`` and ``observation.environment_state`` by the dataset's
:class:`~ndp_il.envs.observation_layout.ObservationLayout`: the task's ``s`` for a dataset of a
task, their concatenation otherwise), ``a`` the action, ``a_{t-1}`` / ``a_{t-2}`` the previous
two, ``k`` actions per plan. One model and one configuration: the network, the DMP layer, the
replanning queue, the loss and the spec (:func:`ndp_il.envs.policy_spec.resolve_policy_spec`:
the task's defaults, ``k`` included) are those of :class:`ndp_il.models.ndp_policy.NDPPolicy`,
and which dataset features are read, ignored or refused is
:func:`ndp_il.data.robot_features.choose_features`, as for ``ndp-il train``. This class only
maps LeRobot's batches onto the model: :meth:`NDPPolicy.forward` returns the masked MSE of
the next ``k`` actions, :meth:`NDPPolicy.select_action` replans one DMP every ``k`` steps.

When the policy is made from a dataset, ``y``, ``task``, ``k`` and ``m`` are resolved and the
input features are cut to those read (a bool or int64 ``observation.*`` feature, a second
camera, a camera of a state policy are left out, and said in one log line); all of it is
saved in the config, so ``from_pretrained`` rebuilds the same policy.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy

from ndp_il.core.errors import param
from ndp_il.data.robot_features import choose_features
from ndp_il.envs.observation_layout import ObservationLayout
from ndp_il.envs.policy_spec import PolicySpec, resolve_policy_spec
from ndp_il.lerobot.configuration_ndp import (
    ACTION_KEY,
    ENVIRONMENT_KEY,
    HISTORY,
    STATE_KEY,
    NDPConfig,
)
from ndp_il.models.backbones import CAMERA_SIDE
from ndp_il.models.ndp_policy import NDPPolicy as RobotNDP
from ndp_il.models.normalizer import MIN_STD, Normalizer

log = logging.getLogger(__name__)


def _dataset_task(dataset_meta) -> str | None:
    root = getattr(dataset_meta, "root", None)
    if root is None:
        return None
    from ndp_il.data.robot_dataset import dataset_task

    return dataset_task(Path(root))


def _stat(stats, key: str, name: str) -> list[float]:
    value = stats[key][name]
    return [float(v) for v in torch.as_tensor(value).flatten()]


def _longest_episode(dataset_meta) -> int:
    try:
        return int(max(dataset_meta.episodes["length"]))
    except (AttributeError, KeyError, TypeError, ValueError):
        return 1


class NDPPolicy(PreTrainedPolicy):
    """``--policy.type=ndp`` (see the module docstring)."""

    config_class = NDPConfig
    name = "ndp"

    def __init__(self, config: NDPConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        from ndp_il.envs.registry import task_spec

        if dataset_meta is not None:  # made to be trained: the dataset decides
            config.task = _dataset_task(dataset_meta)
            self._choose_features(config, dataset_meta.features)
        spec_of_task = None if config.task is None else task_spec(config.task)
        self.stored = ObservationLayout.of_dataset(config.input_features, spec_of_task)
        state, environment = self.stored.sizes
        layout = {"state_dim": state, "environment_dim": environment,
                  "act_dim": config.output_features[ACTION_KEY].shape[0],
                  "max_steps": (_longest_episode(dataset_meta) if dataset_meta is not None
                                else max(config.k or 1, 1)),
                  "action_names": []}
        spec = resolve_policy_spec(config.y, config.task, layout, integrates_actions=True)
        image = next(iter(config.image_features), None)
        self.camera_key = image
        self.model = RobotNDP(config.model_config(), spec=spec, camera=image,
                              normalizer=self._normalizer(spec, dataset_stats))
        inner = self.model.config
        config.resolve(y=spec.y_source, task=spec.task, k=inner.k, m=inner.m)
        self.config = config
        self.spec: PolicySpec = spec

    def _choose_features(self, config: NDPConfig, features) -> None:
        """Cut the input features to those NDP reads (``choose_features``), or refuse."""
        from ndp_il.envs.registry import task_spec

        offered = {key: value for key, value in features.items()
                   if key in config.input_features or key == ACTION_KEY}
        use = choose_features(offered, None if config.task is None else task_spec(config.task),
                              model="ndp", dmp=True, inputs=config.inputs, y=config.y,
                              camera_option=param("policy.input_features"))
        config.input_features = {key: value for key, value in config.input_features.items()
                                 if key in use.used}
        log.info(use.summary("ndp", features))

    # -- layout --------------------------------------------------------------------------
    def _normalizer(self, spec: PolicySpec, stats) -> Normalizer | None:
        """The network's own input statistics for ``y = task`` (its state is unnormalised)."""
        if spec.y_source != "task" or stats is None:
            return None  # y = a: LeRobot's processors normalise; a loaded policy has buffers
        values = {}
        for name in ("mean", "std"):
            parts = {STATE_KEY: torch.tensor(_stat(stats, STATE_KEY, name), dtype=torch.float64)}
            if self.stored.has_environment:
                parts[ENVIRONMENT_KEY] = torch.tensor(_stat(stats, ENVIRONMENT_KEY, name),
                                                      dtype=torch.float64)
            values[name] = self.stored.join(parts)
        std = values["std"].clamp_min(MIN_STD)
        return Normalizer({"observation": (tuple(values["mean"].tolist()),
                                           tuple(std.tolist()))})

    def _state(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        state = self.stored.join(batch)
        if state.dim() == 3:  # (B, n_obs_steps = 1, obs)
            state = state[:, -1]
        return state

    def _image(self, batch: dict[str, torch.Tensor]) -> torch.Tensor | None:
        if self.camera_key is None:
            return None
        image = batch[self.camera_key]
        if image.dim() == 5:
            image = image[:, -1]
        if image.shape[-2:] != (CAMERA_SIDE, CAMERA_SIDE):
            image = F.interpolate(image, size=(CAMERA_SIDE, CAMERA_SIDE), mode="area")
        return image

    # -- LeRobot's interface -------------------------------------------------------------
    def get_optim_params(self):  # noqa: D102 - LeRobot's
        return self.parameters()

    def reset(self) -> None:
        """Forget the plan and the previous actions (a new episode)."""
        self.model.reset()

    def forward(self, batch: dict[str, torch.Tensor]):
        """The behaviour-cloning loss: masked MSE of the next ``k`` actions, and its value."""
        actions = batch[ACTION_KEY][:, :HISTORY + self.model.k]  # the window may be longer
        pad = batch.get(f"{ACTION_KEY}_is_pad")
        if pad is None:
            pad = torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device)
        pad = pad[:, :HISTORY + self.model.k]
        rest = torch.as_tensor(self.model.rest_action(), device=actions.device)
        rest = rest.expand(len(actions), -1)
        previous = torch.where(pad[:, HISTORY - 1, None], rest, actions[:, HISTORY - 1])
        before = torch.where(pad[:, 0, None], previous, actions[:, 0])
        inputs = {"state": self._state(batch), "previous_action": previous,
                  "action_before": before, "actions": actions[:, HISTORY:],
                  "mask": (~pad[:, HISTORY:]).float()}
        image = self._image(batch)
        if image is not None:
            inputs["image"] = image
        loss, info = self.model.loss(inputs)
        return loss, info

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, torch.Tensor], **kwargs) -> torch.Tensor:
        """The next ``k`` actions ``(B, k, act)`` from rest (a fresh plan)."""
        state = self._state(batch)
        rest = torch.as_tensor(self.model.rest_action(), device=state.device)
        rest = rest.expand(len(state), -1)
        inputs = {"state": state, "previous_action": rest, "action_before": rest}
        image = self._image(batch)
        if image is not None:
            inputs["image"] = image
        return self.model.act_chunk(self.model.predict_chunk(inputs))

    @torch.no_grad()
    def select_action(self, batch: dict[str, torch.Tensor], **kwargs) -> torch.Tensor:
        """The next action ``(B, act)``: one DMP plan every ``k`` steps, queued in between."""
        observation = {"state": self._state(batch)}
        image = self._image(batch)
        if image is not None:
            observation["image"] = image
        return self.model.select_action(observation)
