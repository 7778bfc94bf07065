"""The robot data module: collected demonstrations as training batches for robot policies.

Notation: frame ``t`` of an episode holds ``s_t`` and the expert's ``a_t``; ``a_{t-1}`` is the
previous action and ``a_{t-2}`` the one before (at ``t = 0`` both are the policy's rest action,
:meth:`~ndp_il.models.robot_base.RobotPolicy.rest_action`, as its memory after ``reset()``;
at ``t = 1`` ``a_{t-2} = a_{t-1}``). Two sample units:

- :class:`StepChunks`: one sample per frame, ``s_t``, ``a_{t-1}``, ``a_{t-2}`` (the executed
  actions, where the dataset records them beside the labels: DART, DAgger; or the labels,
  ``previous="labels"``) and the next
  ``k`` actions (the labels)
  ``a_t .. a_{t+k-1}`` with a mask that is 0 past the episode's end (padded by repeating the
  last action, masked out of the loss): NDP (replanning every ``k``) and the MLP (``k = 1``).
- :class:`EpisodePaths`: one sample per episode, ``s_0`` and the commanded path of ``y`` in
  action units, ``u_0 .. u_T`` (:meth:`ndp_il.envs.registry.DMPState.path` of the actions),
  held at its last point when the episode is shorter than ``T``: CNN-DMP (one DMP per episode).

:class:`RobotDataModule` splits the episodes into train and validation (by position, the last
``validation_fraction`` of them), fits the observation normaliser on the training frames and
scores a model by its validation loss. The data order does not depend on the model.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from ndp_il.core.errors import NdpError
from ndp_il.data.reader import read_layout
from ndp_il.data.robot_dataset import RobotDemos, load_camera_frames, load_robot_dataset
from ndp_il.data.robot_features import FeatureUse, choose_features
from ndp_il.models.normalizer import Normalizer
from ndp_il.training.config import PREVIOUS_ACTIONS


def previous_actions(actions: np.ndarray, rest: np.ndarray | None = None,
                     lag: int = 1) -> np.ndarray:
    """``a_{t-lag}`` for every frame of one episode (``rest`` before ``t = 0``; default 0).

    With ``lag = 2`` the first step past the start repeats ``a_0`` (``a_{t-2} = a_{t-1}`` while
    only one action is known), as :meth:`~ndp_il.models.robot_base.RobotPolicy.select_action`.
    """
    shifted = np.empty_like(actions)
    shifted[:] = 0 if rest is None else rest
    if len(actions) > lag:
        shifted[lag:] = actions[:len(actions) - lag]
    if lag == 2 and len(actions) > 1:
        shifted[1] = actions[0]
    return shifted


class StepChunks:
    """Per-frame samples with the next ``k`` actions (see the module docstring)."""

    def __init__(self, demos: RobotDemos, k: int, images: bool = False,
                 rest: np.ndarray | None = None, previous: str = "executed"):
        self.k = k
        self.state = torch.from_numpy(np.concatenate(demos.states))
        # camera frames stay uint8 (B, 3, 64, 64) until a batch is drawn
        self.image = (torch.from_numpy(np.concatenate(demos.images)).permute(0, 3, 1, 2)
                      .contiguous() if images else None)
        # the previous actions: those the robot executed (DART's noisy, DAgger's learner
        # actions, where recorded), what the policy will have done when it acts; or the labels
        if previous not in PREVIOUS_ACTIONS:
            raise NdpError(f"previous actions must be 'executed' or 'labels', not {previous!r}")
        executed = demos.actions if demos.executed is None or previous == "labels" \
            else demos.executed
        self.previous_action = torch.from_numpy(
            np.concatenate([previous_actions(a, rest) for a in executed]))
        self.action_before = torch.from_numpy(
            np.concatenate([previous_actions(a, rest, lag=2) for a in executed]))
        self.action = torch.from_numpy(np.concatenate(demos.actions))
        index, mask, start = [], [], 0
        offsets = np.arange(k)
        for actions in demos.actions:
            n = len(actions)
            ahead = np.arange(n)[:, None] + offsets[None, :]
            mask.append(ahead < n)
            index.append(start + np.minimum(ahead, n - 1))
            start += n
        self.chunk_index = torch.from_numpy(np.concatenate(index))
        self.mask = torch.from_numpy(np.concatenate(mask).astype(np.float32))

    def __len__(self) -> int:
        return len(self.state)

    def batch(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """Rows ``index``: state, previous_action, action_before, actions ``(B, k)``, mask."""
        batch = {"state": self.state[index], "previous_action": self.previous_action[index],
                 "action_before": self.action_before[index],
                 "actions": self.action[self.chunk_index[index]], "mask": self.mask[index]}
        if self.image is not None:
            batch["image"] = self.image[index].float() / 255.0
        return batch

    def to(self, device) -> StepChunks:
        """Move every tensor to ``device`` (in place); returns self."""
        for name in ("state", "previous_action", "action_before", "action", "chunk_index", "mask",
                     "image"):
            if getattr(self, name) is not None:
                setattr(self, name, getattr(self, name).to(device))
        return self


class EpisodePaths:
    """Per-episode samples: ``s_0`` and the commanded path ``u_0 .. u_T`` (action units)."""

    def __init__(self, demos: RobotDemos, model, n_steps: int):
        self.n_steps = n_steps
        first = np.stack([s[0] for s in demos.states])
        self.state = torch.from_numpy(first)
        rest = torch.from_numpy(model.rest_action()).expand(len(demos), -1)
        u0, _ = model.dmp_start({"state": self.state, "previous_action": rest,
                                 "action_before": rest})
        paths = []
        for i, actions in enumerate(demos.actions):
            acts = model.to_units(torch.from_numpy(np.array(actions[:n_steps])))
            path = model.spec.y.path(u0[i:i + 1], acts[None])[0]
            path = torch.cat([u0[i:i + 1], path])
            if len(path) < n_steps + 1:
                path = torch.cat([path, path[-1:].expand(n_steps + 1 - len(path), -1)])
            paths.append(path)
        self.path = torch.stack(paths)
        self.dmp_target: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.state)

    def batch(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """``state (B, obs)`` = ``s_0``, ``path (B, T + 1, dim)``, ``dmp_target`` if set."""
        batch = {"state": self.state[index], "path": self.path[index]}
        if self.dmp_target is not None:
            batch["dmp_target"] = self.dmp_target[index]
        return batch

    def to(self, device) -> EpisodePaths:
        """Move every tensor to ``device`` (in place); returns self."""
        self.state, self.path = self.state.to(device), self.path.to(device)
        if self.dmp_target is not None:
            self.dmp_target = self.dmp_target.to(device)
        return self


def samples(demos: RobotDemos, model, previous: str = "executed") -> StepChunks | EpisodePaths:
    """The sample unit ``model`` trains on (``model.sample_unit``: steps or episodes).

    ``previous``: :class:`StepChunks`' previous actions; episodes (CNN-DMP) have none.
    """
    if model.sample_unit == "steps":
        return StepChunks(demos, model.chunk, images=model.uses_images, rest=model.rest_action(),
                          previous=previous)
    return EpisodePaths(demos, model, model.chunk)


class RobotDataModule:
    """Train / validation episodes of a collected dataset, the normaliser, the evaluator hook.

    Args:
        dataset: a robot dataset: one written by ``ndp-il collect``, or any LeRobot dataset
            with ``observation.state`` and ``action``
            (:func:`ndp_il.data.robot_dataset.load_robot_dataset`).
        normalizer: the run's normaliser (a resumed run); None fits it on the train frames.
        validation_fraction: share of the episodes held out for the validation loss (at least
            one episode when there are two or more; 0: none, all of them train).
        max_episodes: use the first this many episodes (None: all).
        previous_actions: ``executed`` or ``labels``, the per-step samples' previous actions
            (:class:`~ndp_il.training.config.TrainConfig`).
        camera: the camera an image policy reads (``--camera``; None: the only one).

    Which features a model reads is :func:`ndp_il.data.robot_features.choose_features`' (the
    LeRobot plugin asks it too), decided in :meth:`model_context` and recorded by
    :meth:`describe`.
    """

    kind = "robot"

    def __init__(self, dataset: str | Path, normalizer: Normalizer | None = None, *,
                 validation_fraction: float = 0.1, max_episodes: int | None = None,
                 previous_actions: str = "executed", camera: str | None = None):
        self.dataset, self.max_episodes = Path(dataset), max_episodes
        self.camera_choice = camera
        self.feature_use: FeatureUse | None = None
        self.previous_actions = previous_actions
        self.validation_fraction = validation_fraction
        self._split(load_robot_dataset(dataset, max_episodes=max_episodes))
        self.normalizer = normalizer or Normalizer.fit(
            observation=np.concatenate(self.train_demos.states),
            action=np.concatenate(self.train_demos.actions))
        self.train: StepChunks | EpisodePaths | None = None
        self.val: StepChunks | EpisodePaths | None = None

    def _split(self, demos: RobotDemos) -> None:
        self.demos = demos
        n = len(demos)
        n_val = 0 if n < 2 or self.validation_fraction == 0 else \
            max(1, math.floor(self.validation_fraction * n))
        self.train_demos = demos.subset(range(n - n_val))
        self.val_demos = demos.subset(range(n - n_val, n))

    def choose_features(self, model_name: str, model_config=None) -> FeatureUse:
        """Which features ``model_name`` reads of this dataset, or a one-line refusal."""
        from ndp_il.envs.registry import task_spec
        from ndp_il.models import model_class

        cls = model_class(model_name, "robot")
        config = cls.config_class.from_dict(model_config)
        inputs = getattr(config, "inputs", "image" if cls.requires_images else "state")
        spec = None if self.demos.task is None else task_spec(self.demos.task)
        self.feature_use = choose_features(
            read_layout(self.dataset).features, spec, model=model_name,
            dmp=cls.integrates_actions, inputs=inputs, y=getattr(config, "y", "auto"),
            camera=self.camera_choice)
        self.demos.camera = self.feature_use.camera
        return self.feature_use

    def model_context(self, model_name: str | None = None, model_config=None) -> dict:
        """What building a policy needs from the data: task, normaliser, camera stream.

        With ``model_name`` the features it reads are chosen first (:meth:`choose_features`).
        """
        if model_name is not None:
            self.choose_features(model_name, model_config)
        return {"task": self.demos.task, "normalizer": self.normalizer,
                "camera": self.demos.camera, "layout": self.demos.layout}

    def describe(self) -> dict:
        """What the checkpoint records about the data."""
        record = {"task": self.demos.task, "demo_seeds": self.demos.demo_seeds,
                  "train_episodes": len(self.train_demos), "val_episodes": len(self.val_demos),
                  "camera": self.demos.camera, "layout": self.demos.layout}
        if self.feature_use is not None:
            record["features"] = {"used": list(self.feature_use.used),
                                  "ignored": dict(self.feature_use.ignored)}
        return record

    def training_data(self, model) -> StepChunks | EpisodePaths:
        """The data hook and the target hook: the model's samples, with its targets."""
        if getattr(model, "uses_images", False) and self.demos.images is None:
            self.demos.images = load_camera_frames(self.dataset, model.image_side,
                                                   max_episodes=self.max_episodes,
                                                   camera=self.demos.camera)
            self._split(self.demos)
        self.train = samples(self.train_demos, model, self.previous_actions)
        self.val = (samples(self.val_demos, model, self.previous_actions)
                    if len(self.val_demos) else None)
        model.prepare_targets(self.train, [self.val] if self.val is not None else [])
        return self.train

    def to(self, device) -> None:
        """Move the samples to ``device``."""
        for part in (self.train, self.val):
            if part is not None:
                part.to(device)

    @torch.no_grad()
    def evaluate(self, model) -> dict[str, float]:
        """The evaluator hook: the model's loss on the validation episodes."""
        if self.val is None:
            return {}
        was_training = model.training
        model.eval()
        losses, weights = [], []
        for start in range(0, len(self.val), 4096):
            index = torch.arange(start, min(start + 4096, len(self.val)),
                                 device=self.val.state.device)
            loss, _ = model.loss(self.val.batch(index))
            losses.append(float(loss))
            weights.append(len(index))
        model.train(was_training)
        if not all(math.isfinite(v) for v in losses):
            raise NdpError("validation loss is not finite")
        return {"val_loss": float(np.average(losses, weights=weights))}
