"""Collected robot datasets read in bulk for behaviour cloning, and which kind a dataset is.

Notation: episode ``e`` has ``n_e`` frames ``(s_t, a_t)``, ``t = 0 .. n_e - 1`` (``s`` the
observation, ``a`` the action the expert took in ``s_t``). ``s`` is stored split as LeRobot's
policies expect (``observation.state`` = the robot's entries ``s[robot_index]``,
``observation.environment_state`` = the objects and goals ``s[environment_index]``) or, in
datasets collected before that, whole in ``observation.state``; both read back as ``s``.
The task comes from ``meta/ndp_il.json`` (written by ``ndp-il collect``), or else from the
episodes' task text matched against the task specs (a dataset imported from HDF5, say). The
demonstration seeds are every reset seed the collection tried (kept or not), so that
evaluation can refuse overlapping seeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ndp_il.core.errors import NdpError
from ndp_il.data.episodes import read_project_meta, read_tasks
from ndp_il.data.reader import check_features, read_columns, read_layout, vector_frames

DIGIT_KEYS = ("observation.image", "label")
ROBOT_KEYS = ("observation.state", "action")
ENVIRONMENT_KEY = "observation.environment_state"


def dataset_kind(root: str | Path) -> str:
    """``"digits"`` or ``"robot"``, from ``meta/ndp_il.json`` or else the features.

    Raises:
        NdpError: when ``root`` is not a LeRobot dataset or holds neither kind.
    """
    layout = read_layout(root)
    meta = read_project_meta(root) or {}
    if meta.get("kind") in ("digits", "robot"):
        return str(meta["kind"])
    features = layout.features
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
        task: the task name.
        states: per episode ``(n_e, obs_dim)`` float32 observations ``s``.
        actions: per episode ``(n_e, act_dim)`` float32 actions ``a``.
        seeds: per episode its reset seed (-1 when the dataset does not record it).
        demo_seeds: ``[low, high)`` of every reset seed the collection used, or None.
        camera: the camera stream's feature key, or None (state only).
        images: per episode ``(n_e, side, side, 3)`` uint8 frames of the camera, resized, when
            they were asked for (else None).
    """

    task: str
    states: list[np.ndarray]
    actions: list[np.ndarray]
    seeds: np.ndarray
    demo_seeds: tuple[int, int] | None
    camera: str | None = None
    images: list[np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.states)

    def subset(self, index) -> RobotDemos:
        """The episodes at positions ``index``."""
        index = list(index)
        images = None if self.images is None else [self.images[i] for i in index]
        return RobotDemos(self.task, [self.states[i] for i in index],
                          [self.actions[i] for i in index], self.seeds[index], self.demo_seeds,
                          self.camera, images)



def _task_of(root: Path, meta: dict) -> str:
    from ndp_il.envs.registry import TASK_SPECS

    if meta.get("task") in TASK_SPECS:
        return str(meta["task"])
    texts = set(read_tasks(root))
    for name, spec in TASK_SPECS.items():
        if spec.description in texts:
            return name
    raise NdpError(f"{root}: cannot tell which task the episodes are from (no meta/ndp_il.json "
                   f"task and no known task text)")


def resize_frames(frames: np.ndarray, side: int) -> np.ndarray:
    """``(n, H, W, 3)`` uint8 -> ``(n, side, side, 3)`` (area interpolation)."""
    import cv2

    out = np.empty((len(frames), side, side, 3), dtype=np.uint8)
    for i, frame in enumerate(frames):
        out[i] = cv2.resize(frame, (side, side), interpolation=cv2.INTER_AREA)
    return out


def load_camera_frames(root: str | Path, side: int, *,
                       max_episodes: int | None = None) -> list[np.ndarray]:
    """Per episode ``(n_e, side, side, 3)`` uint8 frames of the dataset's camera stream.

    The stream may be an ``image`` feature (PNG frames in the parquet files) or a ``video``
    feature (MP4 files, decoded with PyAV). One episode is decoded at a time, so memory holds
    the resized frames only.
    """
    from ndp_il.data.episodes import episode_feature, iter_episodes

    layout = read_layout(root)
    camera = next((k for k in layout.features if k.startswith("observation.images.")), None)
    if camera is None:
        raise NdpError(f"{root} has no camera stream (observation.images.*); collect it "
                       f"with --video")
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
        NdpError: when ``root`` is not a readable robot dataset of a known task, its shapes do
            not match the task, or it holds NaN / inf.
    """
    from ndp_il.envs.registry import TASK_SPECS

    root = Path(root)
    layout = read_layout(root)
    meta = read_project_meta(root) or {}
    task = _task_of(root, meta)
    spec = TASK_SPECS[task]
    split = ENVIRONMENT_KEY in layout.features
    expected = {"observation.state": ("float32", (len(spec.robot_index) if split
                                                  else spec.obs_dim,)),
                "action": ("float32", (spec.act_dim,))}
    if split:
        expected[ENVIRONMENT_KEY] = ("float32", (len(spec.environment_index),))
    check_features(layout, expected, f"a {task} dataset")
    names = list(expected)
    has_seed = "episode_seed" in layout.features
    columns = read_columns(layout, names + (["episode_seed"] if has_seed else []))
    values = {name: vector_frames(columns[name], "float32") for name in names}
    for name, frames in values.items():
        if not np.isfinite(frames).all():
            raise NdpError(f"{root}: {name} contains NaN or inf")
    actions = values["action"]
    states = values["observation.state"]
    if split:  # s = the robot's entries and the environment's, back in the env's order
        states = np.empty((len(actions), spec.obs_dim), dtype=np.float32)
        states[:, list(spec.robot_index)] = values["observation.state"]
        states[:, list(spec.environment_index)] = values[ENVIRONMENT_KEY]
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
    return RobotDemos(task, [states[a:b] for a, b in bounds], [actions[a:b] for a, b in bounds],
                      seeds, demo_seeds, camera, images)
