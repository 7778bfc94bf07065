"""NDP as a LeRobot policy: a thin ``PreTrainedPolicy`` around ndp-il's own robot NDP.

Notation as in :mod:`ndp_il.models.ndp_policy`: ``s`` the observation (``observation.state``
and ``observation.environment_state``, in the task's order for ``y = task``, concatenated for
``y = a``), ``a`` the action, ``a_{t-1}`` / ``a_{t-2}`` the previous two, ``k`` actions per
plan. The network, the DMP layer, the replanning queue and the loss are those of
:class:`ndp_il.models.ndp_policy.NDPPolicy` (one implementation; this class only maps LeRobot's
batches onto it): :meth:`NDPPolicy.forward` returns the masked MSE of the next ``k`` actions,
:meth:`NDPPolicy.select_action` replans one DMP every ``k`` steps.

The DMP state ``y`` (:mod:`ndp_il.lerobot.configuration_ndp`) is resolved when the policy is
made from a dataset: ``auto`` takes the task a ``ndp-il collect`` dataset names
(``meta/ndp_il.json``), else ``y = a``. The resolved ``y`` and ``task`` are saved in the
config, so ``from_pretrained`` rebuilds the same policy.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.policies.pretrained import PreTrainedPolicy

from ndp_il.core.errors import NdpError
from ndp_il.envs.policy_spec import PolicySpec, feature_policy_spec, task_policy_spec
from ndp_il.lerobot.configuration_ndp import (
    ACTION_KEY,
    ENVIRONMENT_KEY,
    HISTORY,
    STATE_KEY,
    NDPConfig,
)
from ndp_il.models.backbones import CAMERA_SIDE
from ndp_il.models.ndp_policy import NDPPolicy as RobotNDP
from ndp_il.models.ndp_policy import NDPPolicyConfig
from ndp_il.models.normalizer import MIN_STD, Normalizer


def _dataset_task(dataset_meta) -> str | None:
    root = getattr(dataset_meta, "root", None)
    if root is None:
        return None
    from ndp_il.data.robot_dataset import dataset_task

    return dataset_task(Path(root))


def _stat(stats, key: str, name: str) -> list[float]:
    value = stats[key][name]
    return [float(v) for v in torch.as_tensor(value).flatten()]


class NDPPolicy(PreTrainedPolicy):
    """``--policy.type=ndp`` (see the module docstring)."""

    config_class = NDPConfig
    name = "ndp"

    def __init__(self, config: NDPConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        if dataset_meta is not None and config.y in ("auto", "task"):
            task = _dataset_task(dataset_meta)
            if config.y == "task" and task is None:
                raise NdpError("NDPConfig.y=task needs a dataset of one of ndp-il's tasks "
                                 "(meta/ndp_il.json); this one names none: use y=action")
            config.resolve_y("task" if task is not None else "action", task)
        elif config.y == "auto":  # no dataset (a policy made from an env): y = a
            config.resolve_y("action", None)
        self.config = config
        self.spec = self._spec()
        image = next(iter(config.image_features), None)
        self.camera_key = image
        inner = NDPPolicyConfig(hidden=config.hidden, layers=config.layers, k=config.k,
                                m=config.m, n_basis=config.n_basis, alpha_z=config.alpha_z,
                                alpha_x=config.alpha_x, tau=config.tau, kernel=config.kernel,
                                w_scale=config.w_scale,
                                inputs="image" if image is not None else "state",
                                gripper=config.gripper, y=self.spec.y_source)
        self.model = RobotNDP(inner, spec=self.spec, camera=image,
                              normalizer=self._normalizer(dataset_stats))

    # -- layout --------------------------------------------------------------------------
    def _sizes(self) -> tuple[int, int, int]:
        features = self.config.input_features
        state = features[STATE_KEY].shape[0]
        environment = features[ENVIRONMENT_KEY].shape[0] if ENVIRONMENT_KEY in features else 0
        return state, environment, self.config.output_features[ACTION_KEY].shape[0]

    def _spec(self) -> PolicySpec:
        state, environment, act = self._sizes()
        if self.config.y == "task":
            spec = task_policy_spec(self.config.task, "task")
            if (state + environment, act) != (spec.obs_dim, spec.act_dim):
                raise NdpError(f"the features ({state} + {environment} observation, {act} "
                                 f"action entries) do not match {self.config.task}'s "
                                 f"({spec.obs_dim}, {spec.act_dim})")
            return spec
        return feature_policy_spec(state, environment, act, max_steps=self.config.k)

    def _normalizer(self, stats) -> Normalizer | None:
        """The network's own input statistics for ``y = task`` (its state is unnormalised)."""
        if self.spec.y_source != "task" or stats is None:
            return None  # y = a: LeRobot's processors normalise; a loaded policy has buffers
        mean = torch.zeros(self.spec.obs_dim, dtype=torch.float64)
        std = torch.ones(self.spec.obs_dim, dtype=torch.float64)
        order = self._order()
        values = {"mean": [], "std": []}
        for name in values:
            values[name] = _stat(stats, STATE_KEY, name)
            if ENVIRONMENT_KEY in self.config.input_features:
                values[name] += _stat(stats, ENVIRONMENT_KEY, name)
        mean[order] = torch.tensor(values["mean"], dtype=torch.float64)
        std[order] = torch.tensor(values["std"], dtype=torch.float64).clamp_min(MIN_STD)
        return Normalizer({"observation": (tuple(mean.tolist()), tuple(std.tolist()))})

    def _order(self) -> torch.Tensor:
        """Where ``[observation.state, environment_state]`` go in the policy's ``s``."""
        if self.spec.y_source == "task" and ENVIRONMENT_KEY in self.config.input_features:
            return torch.tensor([*self.spec.robot_index, *self.spec.environment_index])
        return torch.arange(self.spec.obs_dim)

    def _state(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = [batch[STATE_KEY]]
        if ENVIRONMENT_KEY in self.config.input_features:
            parts.append(batch[ENVIRONMENT_KEY])
        joined = torch.cat(parts, dim=-1)
        if joined.dim() == 3:  # (B, n_obs_steps = 1, obs)
            joined = joined[:, -1]
        state = torch.empty_like(joined)
        state[:, self._order().to(joined.device)] = joined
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
        actions = batch[ACTION_KEY]
        pad = batch.get(f"{ACTION_KEY}_is_pad")
        if pad is None:
            pad = torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device)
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
        observation = {"observation.state": self._state(batch)}
        image = self._image(batch)
        if image is not None:
            observation["observation.image"] = image
        return self.model.select_action(observation)
