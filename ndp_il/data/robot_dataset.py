"""Collected robot datasets read in bulk for behaviour cloning, and which kind a dataset is.

Notation: episode ``e`` has ``n_e`` frames ``(s_t, a_t)``, ``t = 0 .. n_e - 1`` (``s`` the
observation, ``a`` the action the expert took in ``s_t``). ``s`` is stored split as LeRobot's
policies expect (``observation.state`` = the robot's entries ``s[robot_index]``,
``observation.environment_state`` = the objects and goals ``s[environment_index]``) or, in
datasets collected before that, whole in ``observation.state``; both read back as ``s``.
The task comes from ``meta/ndp_il.json`` (written by ``ndp-il collect``), or else from the
episodes' task text matched against the task specs (a dataset imported from HDF5, say). A
dataset of none of the tasks (one written by LeRobot's own ``LeRobotDataset`` writer, say) is
read from its features alone: ``s`` = ``observation.state`` followed by
``observation.environment_state`` when present (float32 or float64 vectors), the task is None
and :attr:`RobotDemos.layout` describes the sizes a policy is built for
(:func:`ndp_il.envs.policy_spec.feature_policy_spec`). The demonstration seeds are every reset
seed the collection tried (kept or not), so that evaluation can refuse overlapping seeds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ndp_il.core.errors import NdpError, param
from ndp_il.data.episodes import read_project_meta, read_tasks
from ndp_il.data.reader import check_features, read_columns, read_layout, vector_frames
from ndp_il.envs.observation_layout import (
    ACTION_KEY,
    CAMERA_PREFIX,
    ENVIRONMENT_KEY,
    STATE_KEY,
    ObservationLayout,
)

DIGIT_KEYS = ("observation.image", "label")
ROBOT_KEYS = (STATE_KEY, ACTION_KEY)
EXECUTED_KEY = "executed_action"
"""The action the robot executed where it differs from the label ``action`` (DART's noisy
action, DAgger's learner action); not ``action...``, which LeRobot would take for an output."""


def dataset_kind(root: str | Path) -> str:
    """``"digits"`` or ``"robot"``, from the features (any LeRobot dataset, ours or not).

    Raises:
        NdpError: when ``root`` is not a LeRobot dataset or holds neither kind.
    """
    features = read_layout(root).features
    if all(k in features for k in DIGIT_KEYS):
        return "digits"
    if all(k in features for k in ROBOT_KEYS):
        return "robot"
    raise NdpError(f"{root} is neither a digit dataset ({', '.join(DIGIT_KEYS)}) nor a robot "
                   f"dataset ({', '.join(ROBOT_KEYS)})")


@dataclass
class RobotDemos:
    """The episodes of a collected dataset, as numpy arrays.

    Attributes:
        task: the task name, or None for a dataset of no task (see :attr:`layout`).
        states: per episode ``(n_e, obs_dim)`` float32 observations ``s``.
        actions: per episode ``(n_e, act_dim)`` float32 actions ``a``.
        seeds: per episode its reset seed (-1 when the dataset does not record it).
        demo_seeds: ``[low, high)`` of every reset seed the collection used, or None.
        camera: the camera stream's feature key, or None (state only).
        images: per episode ``(n_e, side, side, 3)`` uint8 frames of the camera, resized, when
            they were asked for (else None).
        executed: per episode ``(n_e, act_dim)`` the executed actions (:data:`EXECUTED_KEY`)
            where the dataset records them (the labels ``actions`` are then the expert's),
            else None.
        layout: the sizes of the data: ``state_dim`` (``observation.state``),
            ``environment_dim`` (``observation.environment_state``, 0 without), ``act_dim``,
            ``max_steps`` (the longest episode) and ``action_names`` (the feature's names).
    """

    task: str
    states: list[np.ndarray]
    actions: list[np.ndarray]
    seeds: np.ndarray
    demo_seeds: tuple[int, int] | None
    camera: str | None = None
    images: list[np.ndarray] | None = None
    layout: dict | None = None
    executed: list[np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.states)

    def subset(self, index) -> RobotDemos:
        """The episodes at positions ``index``."""
        index = list(index)
        images = None if self.images is None else [self.images[i] for i in index]
        return RobotDemos(self.task, [self.states[i] for i in index],
                          [self.actions[i] for i in index], self.seeds[index], self.demo_seeds,
                          self.camera, images, self.layout,
                          None if self.executed is None else [self.executed[i] for i in index])



def _task_of(root: Path, meta: dict) -> str | None:
    """The dataset's task: its ``meta/ndp_il.json`` task, else a matching task text, else None."""
    from ndp_il.envs.registry import TASK_SPECS, task_spec

    if "task" in meta:
        task_spec(str(meta["task"]))  # a task that is not registered (a missing plugin) fails
        return str(meta["task"])
    texts = set(read_tasks(root))
    for name, spec in TASK_SPECS.items():
        if spec.description in texts:
            return name
    return None


def task_named(text: object) -> str | None:
    """The registered task that ``text`` names (its name, gymnasium id or description), or None.

    Case is ignored, as ``ndp-il dataset import --task`` ignores it.
    """
    from ndp_il.envs.registry import TASK_SPECS

    if not isinstance(text, str) or not text:
        return None
    wanted = text.casefold()
    return next((name for name, spec in TASK_SPECS.items()
                 if wanted in {spec.name.casefold(), spec.env_id.casefold(),
                               spec.description.casefold()}), None)


def recorded_task(meta: Mapping | None) -> str | None:
    """The registered task a dataset's ``meta/ndp_il.json`` says it holds, or None.

    Only ndp-il's robot records count (``kind: robot``: a collection, a DAgger run, a merge,
    or an import of their export): their features are in ndp-il's convention. A foreign
    file's import (``kind: hdf5_import``) records the task text it was given, over features
    mapped from another tool's names, so it claims no task's layout.
    """
    if not isinstance(meta, Mapping) or meta.get("kind") != "robot":
        return None
    return task_named(meta.get("task"))


def _feature_names(feature: Mapping) -> list[str] | None:
    names = feature.get("names")
    if isinstance(names, dict):  # LeRobot also writes {"axes": [...]} / {"motors": [...]}
        names = next(iter(names.values()), None)
    return [str(n) for n in names] if isinstance(names, list) else None


def task_feature_problem(features: Mapping[str, Mapping], task: str) -> str | None:
    """What in a dataset's ``features`` contradicts ``task``'s, or None when they agree.

    Compared: ``observation.state`` (the robot's entries, or all of ``s`` in a dataset
    collected before ``s`` was split), ``observation.environment_state`` when present, and
    ``action``: their shapes, and their entry names where the features name them (a file of
    another tool may not). A record naming one task over another task's data would have
    training, evaluation and the report take it for what it is not.

    Returns:
        A clause such as ``"observation.state has shape (29,), push's has (8,)"``, or None.
    """
    from ndp_il.envs.registry import task_spec

    spec = task_spec(task)
    stored = ObservationLayout.of_task(spec, split=ENVIRONMENT_KEY in features)
    expected = {**stored.names(spec.observation_names), ACTION_KEY: list(spec.action_names)}
    for key, want in expected.items():
        feature = features.get(key)
        if not isinstance(feature, Mapping):
            return f"it has no {key!r}, which {task}'s data have"
        shape = tuple(feature.get("shape") or ())
        if shape != (len(want),):
            return f"{key} has shape {shape}, {task}'s has ({len(want)},)"
        got = _feature_names(feature)
        if got is not None and got != want:
            first = next(i for i, (a, b) in enumerate(zip(got, want, strict=True)) if a != b)
            return f"{key} entry {first} is {got[first]!r}, {task}'s is {want[first]!r}"
    return None


def check_demonstrations(root: str | Path, task: str | None = None, *,
                         remedy: str = "") -> None:
    """Refuse, for what it is, a dataset given where robot demonstrations (of ``task``) belong.

    The kind comes first (digit-writing data, or neither kind), then the task its
    ``meta/ndp_il.json`` records, then the features against ``task``'s
    (:func:`task_feature_problem`): a later check (its episode count, its seeds) would
    otherwise refuse it for a detail and leave the real problem unsaid. Reads JSON only.

    Args:
        root: the dataset folder.
        task: the task the demonstrations must be of (None: any robot task).
        remedy: what to do, appended to the message (``"use another --demos folder"``).

    Raises:
        NdpError: one line naming what the dataset is and what was expected.
    """
    from ndp_il.core.inputs import peek_dataset

    root = Path(root)
    features = peek_dataset(root)["features"]
    wanted = "robot demonstrations" + (f" of task {task}" if task else "")
    tail = f"; {remedy}" if remedy else ""
    if all(k in features for k in DIGIT_KEYS):
        raise NdpError(f"{root} is a digit-writing dataset, not {wanted}{tail}")
    if not all(k in features for k in ROBOT_KEYS):
        raise NdpError(f"{root} is not {wanted} (it has no "
                       f"{' or '.join(k for k in ROBOT_KEYS if k not in features)}){tail}")
    if task is None:
        return
    recorded = recorded_task(read_project_meta(root))
    if recorded is not None and recorded != task:
        raise NdpError(f"{root} holds robot demonstrations of task {recorded}, not {task}{tail}")
    problem = task_feature_problem(features, task)
    if problem is not None:
        raise NdpError(f"{root} is not {wanted}: {problem}{tail}")


def dataset_task(root: str | Path) -> str | None:
    """The task a robot dataset names (``meta/ndp_il.json`` or its task text), or None."""
    root = Path(root)
    return _task_of(root, read_project_meta(root) or {})


def _vector_feature(layout, name: str) -> tuple[str, int]:
    """``(dtype, length)`` of a float vector feature, or :class:`NdpError` naming the problem."""
    feature = layout.features[name]
    shape = tuple(feature.get("shape", ()))
    if feature.get("dtype") not in ("float32", "float64") or len(shape) != 1 or shape[0] < 1:
        raise NdpError(f"{layout.root}: {name!r} must be a float32 or float64 vector, it is "
                       f"{feature.get('dtype')} of shape {shape}")
    return str(feature["dtype"]), int(shape[0])


def resize_frames(frames: np.ndarray, side: int) -> np.ndarray:
    """``(n, H, W, 3)`` uint8 -> ``(n, side, side, 3)`` (area interpolation)."""
    import cv2

    out = np.empty((len(frames), side, side, 3), dtype=np.uint8)
    for i, frame in enumerate(frames):
        out[i] = cv2.resize(frame, (side, side), interpolation=cv2.INTER_AREA)
    return out


def load_camera_frames(root: str | Path, side: int, *, max_episodes: int | None = None,
                       camera: str | None = None) -> list[np.ndarray]:
    """Per episode ``(n_e, side, side, 3)`` uint8 frames of the dataset's camera stream.

    ``camera`` is the stream's feature key (None: the first ``observation.images.*``). The
    stream may be an ``image`` feature (PNG frames in the parquet files) or a ``video``
    feature (MP4 files, decoded with PyAV). One episode is decoded at a time, so memory holds
    the resized frames only.
    """
    from ndp_il.data.episodes import episode_feature, iter_episodes

    layout = read_layout(root)
    if camera is None:
        camera = next((k for k in layout.features if k.startswith(CAMERA_PREFIX)), None)
    if camera is None:
        raise NdpError(f"{root} has no camera stream (observation.images.*); collect it "
                       f"with {param('video', True)}")
    count = layout.num_episodes if max_episodes is None else min(max_episodes,
                                                                 layout.num_episodes)
    frames = []
    for episode in iter_episodes(layout, [camera]):
        if len(frames) == count:
            break
        frames.append(resize_frames(episode_feature(layout, episode, camera), side))
    return frames


def load_robot_dataset(root: str | Path, *, max_episodes: int | None = None,
                       image_side: int | None = None) -> RobotDemos:
    """Read every episode of a collected robot dataset (the first ``max_episodes``).

    With ``image_side`` the camera frames are decoded too, resized to that square.

    Raises:
        NdpError: when ``root`` is not a readable robot dataset, its shapes do not match its
            task (or are not float vectors), it names a task that is not registered, or it
            holds NaN / inf.
    """
    from ndp_il.envs.registry import task_spec

    root = Path(root)
    layout = read_layout(root)
    meta = read_project_meta(root) or {}
    task = _task_of(root, meta)
    split = ENVIRONMENT_KEY in layout.features
    if task is not None:
        spec = task_spec(task)
        stored = ObservationLayout.of_task(spec, split=split)
        expected = {key: ("float32", shape) for key, shape in stored.shapes().items()}
        expected[ACTION_KEY] = ("float32", (spec.act_dim,))
        check_features(layout, expected, f"a {task} dataset")
    else:  # a dataset of no task: the sizes are the features'
        missing = [key for key in ROBOT_KEYS if key not in layout.features]
        if missing:
            raise NdpError(f"{root} is not a robot dataset: missing "
                           f"{', '.join(repr(k) for k in missing)}")
        expected = {key: _vector_feature(layout, key)
                    for key in (*ROBOT_KEYS, *([ENVIRONMENT_KEY] if split else []))}
        stored = ObservationLayout.of_features(expected[STATE_KEY][1],
                                               expected[ENVIRONMENT_KEY][1] if split else 0)
    names = list(expected)
    if EXECUTED_KEY in layout.features:
        check_features(layout, {EXECUTED_KEY: ("float32", layout.features["action"]["shape"])},
                       "a dataset with executed actions")
        names.append(EXECUTED_KEY)
    has_seed = "episode_seed" in layout.features
    columns = read_columns(layout, names + (["episode_seed"] if has_seed else []))
    values = {name: vector_frames(columns[name], "float32") for name in names}
    for name, frames in values.items():
        if not np.isfinite(frames).all():
            raise NdpError(f"{root}: {name} contains NaN or inf")
    actions = values[ACTION_KEY]
    states = stored.join(values)  # the task's s, or [observation.state, environment_state]
    bounds = layout.episode_bounds()
    if max_episodes is not None:
        bounds = bounds[:max_episodes]
    if len(bounds) == 0 or (bounds[:, 1] <= bounds[:, 0]).any():
        raise NdpError(f"{root} has no episodes (or an empty one)")
    seeds = (vector_frames(columns["episode_seed"], "int64").reshape(-1)[bounds[:, 0]]
             if has_seed else np.full(len(bounds), -1, dtype=np.int64))
    demo_seeds = None
    if "seed" in meta and "next_attempt" in meta:
        demo_seeds = (int(meta["seed"]), int(meta["seed"]) + int(meta["next_attempt"]))
    elif has_seed:
        demo_seeds = (int(seeds.min()), int(seeds.max()) + 1)
    camera = next((k for k in layout.features if k.startswith("observation.images.")), None)
    images = None
    if image_side is not None:
        images = load_camera_frames(root, image_side, max_episodes=max_episodes)
    names = layout.features["action"].get("names")
    if isinstance(names, dict):  # LeRobot also writes {"axes": [...]} / {"motors": [...]}
        names = next(iter(names.values()), None)
    data_layout = {"state_dim": stored.sizes[0], "environment_dim": stored.sizes[1],
                   "act_dim": int(actions.shape[1]),
                   "max_steps": int((bounds[:, 1] - bounds[:, 0]).max()),
                   "action_names": [str(n) for n in names] if isinstance(names, list) else []}
    executed = values.get(EXECUTED_KEY)
    return RobotDemos(task, [states[a:b] for a, b in bounds], [actions[a:b] for a, b in bounds],
                      seeds, demo_seeds, camera, images, data_layout,
                      None if executed is None else [executed[a:b] for a, b in bounds])
