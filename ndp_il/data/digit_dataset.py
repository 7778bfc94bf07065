"""Digit-writing demonstrations as a LeRobot v3.0 dataset: writing and bulk loading.

One episode per digit, ``T + 1 = 301`` frames at :data:`DIGIT_FPS` (the pen writes for 3 s).
Per frame:

- ``observation.image``: the 40x40 digit image, stored with 3 identical channels (lerobot
  0.4.4 image features need 3 channels), the same image in every frame of the episode;
- ``observation.state``: the pen position ``y_t = (x, y)`` in px of that frame;
- ``action``: the next pen position ``y_{t+1}`` (the last frame repeats ``g = y_T``);
- ``label``: the digit class; the task string is ``"write the digit <label>"``.

The train/test split is recorded in ``info.json`` (``splits``: episode ranges ``"a:b"``, as
lerobot writes them) and, with the generator settings, in ``meta/ndp_il.json``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ndp_il.core.atomic import FOLDER, atomic_output, check_free_space, check_output
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.core.progress import progress_bar
from ndp_il.data.digits import IMAGE_SIZE, N_POINTS, DigitStyle, synthesise
from ndp_il.data.reader import (
    DatasetLayout,
    check_features,
    episode_images,
    parse_range,
    read_columns,
    read_layout,
    vector_frames,
)

DIGIT_FPS = 100
# upper estimate of the bytes one digit episode takes on disk (data, episode metadata with
# its statistics); refuses a --num the file system cannot hold before hours of work
BYTES_PER_DIGIT = 25_000
PROJECT_META = "meta/ndp_il.json"
DIGIT_FEATURES = {
    "observation.image": {"dtype": "image", "shape": (IMAGE_SIZE, IMAGE_SIZE, 3),
                          "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": (2,), "names": ["x_px", "y_px"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["x_px", "y_px"]},
    "label": {"dtype": "int64", "shape": (1,), "names": None},
}
REQUIRED = {key: (ft["dtype"], tuple(ft["shape"])) for key, ft in DIGIT_FEATURES.items()}


def digit_task(label: int) -> str:
    """The task string of a digit episode."""
    return f"write the digit {int(label)}"


def digit_episode(image: np.ndarray, trajectory: np.ndarray, label: int) -> dict[str, np.ndarray]:
    """Frames of one digit episode from its ``(40, 40)`` image and ``(T + 1, 2)`` trajectory."""
    n = len(trajectory)
    rgb = np.repeat(image[:, :, None], 3, axis=2)
    return {
        "observation.image": np.broadcast_to(rgb, (n, *rgb.shape)),
        "observation.state": trajectory.astype(np.float32),
        "action": np.concatenate([trajectory[1:], trajectory[-1:]]).astype(np.float32),
        "label": np.full((n, 1), label, dtype=np.int64),
    }


def split_sizes(num: int, test_fraction: float) -> tuple[int, int]:
    """``(train, test)`` episode counts; the test episodes are the last ones."""
    if not 0.0 <= test_fraction < 1.0:
        raise OptionError(f"{param('test_fraction')} must be in [0, 1), got {test_fraction}")
    test = int(round(num * test_fraction))
    return num - test, test


def write_digit_dataset(out: str | Path, *, num: int = 12_000, seed: int = 0,
                        test_fraction: float = 1 / 6, style: DigitStyle = DigitStyle(),
                        overwrite: bool = False, progress: bool = True,
                        chunk: int = 500) -> Path:
    """Synthesise ``num`` digits into a LeRobot dataset at ``out`` (atomically).

    Args:
        out: dataset folder; refused if it exists unless ``overwrite``.
        num: number of digits (episodes); classes cycle 0..9.
        seed: generator seed; the same seed gives the same dataset.
        test_fraction: share of episodes (the last ones) held out as the test split.
        style: generator knobs (jitter, affine ranges, stroke).
        overwrite: replace an existing ``out``.
        progress: show a progress bar.
        chunk: digits synthesised per batch.

    Returns:
        The dataset path.
    """
    if num < 1:
        raise OptionError(f"{param('num')} must be at least 1, got {num}")
    n_train, n_test = split_sizes(num, test_fraction)
    out = Path(out)
    check_output(out, overwrite=overwrite, kind=FOLDER)
    check_free_space(out, num * BYTES_PER_DIGIT, f"{param('num')} {num}")
    from ndp_il.data.writer import LeRobotWriter  # lerobot (~10 s to import): writing only

    with atomic_output(out, overwrite=overwrite, kind=FOLDER) as tmp:
        writer = LeRobotWriter.create(tmp, fps=DIGIT_FPS, features=DIGIT_FEATURES,
                                      robot_type="pen_tracer", repo_id=f"local/{out.name}")
        try:
            with progress_bar(total=num, desc="synthesising digits", unit="digit",
                              disable=not progress) as bar:
                for start in range(0, num, chunk):
                    batch = synthesise(min(chunk, num - start), seed=seed, style=style,
                                       start=start)
                    for image, trajectory, label in zip(batch["image"], batch["trajectory"],
                                                        batch["label"], strict=True):
                        writer.add_episode(digit_episode(image, trajectory, int(label)),
                                           digit_task(int(label)))
                    bar.update(len(batch["label"]))
            splits = {"train": f"0:{n_train}"}
            if n_test:
                splits["test"] = f"{n_train}:{num}"
            writer.set_splits(splits)
            writer.finalize()
        except BaseException:  # Ctrl-C included: nothing may be written after the removal
            writer.abandon()
            raise
        meta = {"kind": "digits", "generator": "ndp_il.data.digits", "seed": seed, "num": num,
                "test_fraction": test_fraction, "splits": splits,
                "style": dataclasses.asdict(style)}
        (tmp / PROJECT_META).write_text(json.dumps(meta, indent=2))
    return out


@dataclass(frozen=True)
class DigitArrays:
    """A digit dataset split in memory.

    ``image (E, 40, 40)`` uint8, ``trajectory (E, T + 1, 2)`` float32 px, ``label (E,)`` int64,
    ``episode_index (E,)``.
    """

    image: np.ndarray
    trajectory: np.ndarray
    label: np.ndarray
    episode_index: np.ndarray

    def __len__(self) -> int:
        return len(self.label)

    def subset(self, index: np.ndarray | slice | range) -> DigitArrays:
        """The episodes at ``index`` (positions in this split)."""
        index = np.arange(len(self))[index] if isinstance(index, (slice, range)) else index
        return DigitArrays(self.image[index], self.trajectory[index], self.label[index],
                           self.episode_index[index])


def load_digit_dataset(root: str | Path) -> dict[str, DigitArrays]:
    """Read every split of a digit dataset in bulk: ``{"train": ..., "test": ...}``.

    Raises:
        NdpError: when ``root`` is not a readable digit dataset (missing files, wrong
            features, inconsistent episodes, NaN trajectories).
    """
    layout = read_layout(root)
    check_features(layout, REQUIRED, "a digit-writing dataset")
    columns = read_columns(layout, ["observation.state", "action", "label"])
    states = vector_frames(columns["observation.state"], "float32")
    if not np.isfinite(vector_frames(columns["action"], "float32")).all():
        raise NdpError(f"{layout.root}: action contains NaN or inf")
    labels = vector_frames(columns["label"], "int64").reshape(-1)
    bounds = layout.episode_bounds()
    lengths = bounds[:, 1] - bounds[:, 0]
    if len(set(lengths.tolist())) != 1:
        raise NdpError(f"{layout.root}: digit episodes must all have the same length, "
                       f"got {sorted(set(lengths.tolist()))[:5]}")
    if lengths[0] != N_POINTS:
        raise NdpError(f"{layout.root}: digit episodes have {lengths[0]} frames, "
                       f"expected {N_POINTS}")
    trajectory = np.stack([states[a:b] for a, b in bounds])
    if not np.isfinite(trajectory).all():
        raise NdpError(f"{layout.root}: observation.state contains NaN or inf")
    images = episode_images(layout, "observation.image")[..., 0]
    all_arrays = DigitArrays(images, trajectory, labels[bounds[:, 0]],
                             layout.episodes["episode_index"].to_numpy())
    return {name: all_arrays.subset(episodes) for name, episodes in read_splits(layout).items()}


def read_splits(layout: DatasetLayout) -> dict[str, range]:
    """The episode ranges of ``info.json``'s splits (all episodes are ``train`` without them).

    Raises:
        NdpError: when a split is malformed or reaches outside the dataset's episodes.
    """
    splits = layout.info.get("splits") or {"train": f"0:{layout.num_episodes}"}
    result = {}
    for name, text in splits.items():
        episodes = parse_range(text)
        if episodes.start < 0 or episodes.stop > layout.num_episodes:
            raise NdpError(f"{layout.root}: split {name!r} = {text} is outside the "
                           f"{layout.num_episodes} episodes")
        result[name] = episodes
    return result
