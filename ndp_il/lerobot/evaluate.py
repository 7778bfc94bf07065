"""``ndp-il eval`` of a LeRobot policy: any ``pretrained_model`` folder, scored in one of the tasks.

Notation: ``s`` the task's observation, ``a`` the action; episode ``i`` resets with seed
``seed + i``, exactly as for ndp-il's own checkpoints (:mod:`ndp_il.evaluation.robots`), and
the episodes run through the same runner and success rule.

A LeRobot policy sees what ``lerobot-eval --env.type=ndp_il`` would give it
(:mod:`ndp_il.lerobot.env`): ``agent_pos`` = ``s[robot_index]``, ``environment_state`` =
``s[environment_index]`` and, for a policy with a camera feature ``observation.images.<cam>``,
``pixels`` = the frame of camera ``<cam>``; then LeRobot's own ``preprocess_observation``,
the policy's saved pre-processor, ``select_action`` and its post-processor. So the two
evaluators give the same per-episode results for the same seeds (tests/test_lerobot_plugin.py).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ndp_il.core.errors import NdpError, param
from ndp_il.envs.observation_layout import (
    CAMERA_PREFIX,
    ENVIRONMENT_KEY,
    STATE_KEY,
    ObservationLayout,
)
from ndp_il.envs.runner import ActingPolicy


def lerobot_policy_config(folder: str | Path) -> dict | None:
    """The ``config.json`` of a LeRobot ``pretrained_model`` folder, or None if it is not one."""
    folder = Path(folder)
    try:
        config = json.loads((folder / "config.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(config, dict) or not isinstance(config.get("type"), str) \
            or "model_config" in config or not (folder / "model.safetensors").is_file():
        return None
    return config


def _shape(feature: Any) -> tuple[int, ...]:
    return tuple(feature.get("shape", ())) if isinstance(feature, dict) else ()


def check_policy_features(config: dict, task: str) -> str | None:
    """Refuse (one line) a policy whose features do not fit ``task``; return its camera.

    Args:
        config: The policy's ``config.json``.
        task: The task it is to act in.

    Returns:
        The camera name of its image feature (None: states only).
    """
    from ndp_il.envs.registry import task_spec

    spec = task_spec(task)
    inputs, outputs = config.get("input_features") or {}, config.get("output_features") or {}
    problems = []
    state = _shape(inputs.get(STATE_KEY))
    stored = ObservationLayout.for_state_size(spec, state[0]) if len(state) == 1 else None
    if stored is None or (not stored.has_environment and ENVIRONMENT_KEY in inputs):
        problems.append(f"{STATE_KEY} {state}")
    elif ENVIRONMENT_KEY in inputs and _shape(inputs[ENVIRONMENT_KEY]) != \
            stored.shapes()[ENVIRONMENT_KEY]:
        problems.append(f"{ENVIRONMENT_KEY} {_shape(inputs[ENVIRONMENT_KEY])}")
    if _shape(outputs.get("action")) != (spec.act_dim,):
        problems.append(f"action {_shape(outputs.get('action'))}")
    cameras = [k.removeprefix(CAMERA_PREFIX) for k in inputs if k.startswith(CAMERA_PREFIX)]
    if len(cameras) > 1:
        problems.append(f"{len(cameras)} cameras (the task renders one)")
    if problems:
        raise NdpError(f"the policy's features do not match {task} ({', '.join(problems)}; "
                       f"{task} has {STATE_KEY} ({len(spec.robot_index)},), {ENVIRONMENT_KEY} "
                       f"({len(spec.environment_index)},), action ({spec.act_dim},))")
    return cameras[0] if cameras else None


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def check_lerobot_policy(folder: str | Path, task: str, device: str = "cpu") -> None:
    """Build a ``pretrained_model`` once and refuse (one line) one that cannot act in ``task``.

    LeRobot's loaders (draccus for ``config.json``, safetensors for the weights, torch for
    their shapes, the processors' own files) raise many kinds of error, each a traceback of
    dozens of lines; any of them while loading is the folder's problem and becomes one line
    naming the folder. The built policy's features are then checked against the task.

    Raises:
        NdpError: The folder does not load as a policy, or its features do not fit ``task``.
    """
    try:
        policy, _, _ = load_lerobot_policy(folder, device)
    except NdpError:
        raise
    except Exception as err:  # noqa: BLE001 - a third-party loader's errors, as one line
        raise NdpError(f"{folder} does not load as a LeRobot policy: {type(err).__name__}: "
                       f"{_first_line(err)}") from None
    features = {side: {key: {"shape": list(feature.shape)} for key, feature in
                       (getattr(policy.config, side) or {}).items()}
                for side in ("input_features", "output_features")}
    check_policy_features(features, task)


def load_lerobot_policy(folder: str | Path, device: str = "cpu"):
    """``(policy, preprocessor, postprocessor)`` of a ``pretrained_model`` folder, by its type."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    config = PreTrainedConfig.from_pretrained(str(folder))
    config.device = device
    policy = get_policy_class(config.type).from_pretrained(str(folder), config=config)
    policy.to(device).eval()
    overrides = {"device_processor": {"device": device}}
    pre, post = make_pre_post_processors(config, pretrained_path=str(folder),
                                         preprocessor_overrides=overrides)
    return policy, pre, post


@dataclass(frozen=True)
class LeRobotPolicySource:
    """A LeRobot ``pretrained_model`` folder as a :class:`~ndp_il.envs.runner.PolicySource`.

    Attributes:
        folder: The ``pretrained_model`` folder.
        task: The task it acts in.
        device: Torch device.
        camera: The camera its image feature names (None: states only).
    """

    folder: str
    task: str
    device: str = "cpu"
    camera: str | None = None

    def check(self) -> None:
        """Load the policy once here and check it fits the task (:func:`check_lerobot_policy`).

        Raises:
            NdpError: One line, before any episode starts.
        """
        check_lerobot_policy(self.folder, self.task, self.device)

    def build(self, env) -> ActingPolicy:
        """Load the policy and its processors (once per process) and bind them to ``env``."""
        import torch
        from lerobot.envs.utils import preprocess_observation

        from ndp_il.envs.registry import task_spec

        spec = task_spec(self.task)
        policy, pre, post = load_lerobot_policy(self.folder, self.device)
        state = policy.config.input_features[STATE_KEY].shape[0]
        stored = ObservationLayout.for_state_size(spec, state)  # checked when loaded

        def act(s: np.ndarray) -> np.ndarray:
            observation: dict[str, Any] = {
                key: value[None]
                for key, value in stored.agent_observation(np.asarray(s, np.float32)).items()}
            if self.camera is not None:
                frame = np.ascontiguousarray(env.render(), dtype=np.uint8)
                observation["pixels"] = {self.camera: frame[None]}
            batch = preprocess_observation(observation)
            batch["task"] = [spec.description]
            with torch.inference_mode():
                action = post(policy.select_action(pre(batch)))
            return action[0].detach().cpu().numpy()

        return ActingPolicy(act, policy.reset)


def training_dataset(folder: str | Path) -> Path | None:
    """The dataset ``lerobot-train`` trained the policy in ``folder`` on (None: not recorded).

    ``train_config.json`` (saved beside the policy) records ``dataset.root`` as it was given,
    possibly relative to the folder ``lerobot-train`` ran in. That folder is found from the
    run's ``output_dir``, recorded the same way: the checkpoint is
    ``<output_dir>/checkpoints/<step>/pretrained_model``, so the run's folder is what is left
    of the checkpoint's path once ``output_dir`` is taken off its end. Without a match the root
    is taken relative to the current folder.
    """
    try:
        train = json.loads((Path(folder) / "train_config.json").read_text())
        root = Path(train["dataset"]["root"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if root.is_absolute():
        return root
    run_dir = Path(os.path.abspath(folder)).parents[2]
    output = Path(str(train.get("output_dir") or ""))
    if output.parts and not output.is_absolute() \
            and run_dir.parts[-len(output.parts):] == output.parts:
        return Path(*run_dir.parts[:-len(output.parts)]) / root
    return root.absolute()


def training_seeds(folder: str | Path) -> list[int] | None:
    """``[low, high)`` of the reset seeds behind the policy's training data, where recorded.

    When the policy's dataset (:func:`training_dataset`) is an ``ndp-il collect`` one, its
    ``meta/ndp_il.json`` gives the seeds (else None: unchecked).
    """
    return _collection_seeds(training_dataset(folder))


def _collection_seeds(root: Path | None) -> list[int] | None:
    """``[low, high)`` of an ``ndp-il collect`` dataset's reset seeds (None: not one)."""
    from ndp_il.data.episodes import read_project_meta

    if root is None:
        return None
    try:
        meta = read_project_meta(root) or {}
        return [int(meta["seed"]), int(meta["seed"]) + int(meta["next_attempt"])]
    except (OSError, ValueError, KeyError, TypeError, NdpError):
        return None


def evaluate_lerobot_policy(folder: str | Path, *, task: str | None, device: str = "cpu",
                            **options: Any) -> dict[str, Any]:
    """Score a LeRobot policy in ``task``, as ``evaluate_robot_checkpoint`` scores ours.

    Args:
        folder: A ``pretrained_model`` folder (``lerobot-train``'s checkpoint).
        task: The task (required: a LeRobot policy does not record one).
        device: Torch device.
        **options: ``episodes``, ``seed``, ``workers``, ``video_dir``, ``video_episodes``,
            ``progress``, ``noise_scale``, ``stop_at_success``.

    Raises:
        NdpError: Without a task, or when the policy's features do not match it (one line).
    """
    from ndp_il.evaluation.robots import evaluate_source

    config = lerobot_policy_config(folder)
    if config is None:
        raise NdpError(f"{folder} is not a LeRobot pretrained_model folder (config.json with "
                       f"a policy type, model.safetensors)")
    if task is None:
        raise NdpError(f"{folder} is a LeRobot policy ({config['type']}): name the task to "
                       f"evaluate it in ({param('task')})")
    camera = check_policy_features(config, task)
    source = LeRobotPolicySource(str(folder), task, device, camera)
    root = training_dataset(folder)  # read once: for the seeds, and why they are missing
    demo_seeds = _collection_seeds(root)
    record = {"model": f"lerobot:{config['type']}", "checkpoint": str(folder),
              "epoch": None, "train_seed": None, "demo_seeds": demo_seeds,
              "seed_overlap_checked": demo_seeds is not None}
    if demo_seeds is None:  # why the evaluation seeds cannot be checked
        record["seed_overlap_note"] = (
            "records no training dataset" if root is None
            else f"was trained on {root}, which is not there" if not root.exists()
            else f"was trained on {root}, which records no ndp-il collection seeds")
    return evaluate_source(source, record, **options)
