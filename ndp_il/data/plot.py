"""``ndp-il dataset plot``: a PNG of a few episodes.

Digit images with their pen paths, or the observation/action curves of robot episodes (under
their first frames when the dataset has a camera), drawn on a
:class:`matplotlib.figure.Figure` (:func:`dataset_figure`); task strings are wrapped, never
cut.

Notation (episodes, frames, features) as in :mod:`ndp_il.data.episodes`.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ndp_il.core.atomic import FILE, atomic_output
from ndp_il.core.errors import NdpError
from ndp_il.data.episodes import (
    DEFAULT_KEYS,
    FLOAT_DTYPES,
    StoredEpisode,
    episode_feature,
    feature_frames,
    iter_episodes,
)
from ndp_il.data.reader import (
    DatasetLayout,
    parse_range,
    read_layout,
)

STYLES = ("-", "--", ":", "-.")  # one line style per episode of a curve plot
STYLE_NAMES = ("solid", "dashed", "dotted", "dash-dot")
MAX_CURVE_FEATURES = 6
FIGURE_WIDTH_IN = 9.0  # curve plots
SUPTITLE_CHARS = 95  # characters a line of a curve plot's title (fontsize 10, 9 in wide)
GRID_TITLE_CHARS = 22  # characters a line of a digit grid cell's title (fontsize 8)


def parse_episodes(text: str | None, num_episodes: int, default: int) -> list[int]:
    """Episode positions from ``"0,3,5"``, ``"2:10"`` or a mix; None = the first ``default``.

    Raises:
        NdpError: for malformed text or episodes outside ``0..num_episodes - 1``.
    """
    if text is None:
        return list(range(min(default, num_episodes)))
    chosen: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            chosen.extend(parse_range(part) if ":" in part else [int(part)])
        except ValueError:
            raise NdpError(f"bad episode list {text!r}; expected e.g. '0,3,5' or '0:8'") from None
    bad = [e for e in chosen if not 0 <= e < num_episodes]
    if bad or not chosen:
        raise NdpError(f"episodes {bad or text!r} are outside the dataset's "
                       f"{num_episodes} episodes")
    return list(dict.fromkeys(chosen))


def _image_key(features: Mapping[str, dict]) -> str | None:
    """The image (or video) feature to draw, if the dataset has one."""
    images = [k for k, ft in features.items() if ft.get("dtype") in ("image", "video")]
    if not images:
        return None
    return "observation.image" if "observation.image" in images else images[0]


def _is_digit_like(features: Mapping[str, dict]) -> bool:
    """A digit dataset: images with a 2-D pen path (``observation.state``) or a ``label``."""
    state = features.get("observation.state") or {}
    label = features.get("label") or {}
    return _image_key(features) is not None and (
        tuple(state.get("shape", ())) == (2,) or tuple(label.get("shape", ())) == (1,))


def _curve_keys(features: Mapping[str, dict]) -> list[str]:
    """The vector features drawn as curves: state and action first, at most 6."""
    keys = [k for k, ft in features.items() if k not in DEFAULT_KEYS
            and ft.get("dtype") in (*FLOAT_DTYPES, "int64", "int32", "bool")
            and len(ft.get("shape", ())) == 1]
    preferred = [k for k in ("observation.state", "action") if k in keys]
    return (preferred + [k for k in keys if k not in preferred])[:MAX_CURVE_FEATURES]


def _wrapped(text: str, width: int) -> str:
    """``text`` on lines of at most ``width`` characters (long words are broken, not cut)."""
    return textwrap.fill(text, width=width, break_long_words=True) if text else text


def _tasks_text(tasks: Sequence[str], width: int) -> str:
    """The distinct tasks, whole, wrapped to ``width`` characters a line."""
    unique = list(dict.fromkeys(t for t in tasks if t))
    if not unique:
        return ""
    label = "task" if len(unique) == 1 else "tasks"
    return _wrapped(f"{label}: " + "; ".join(unique), width)


def _plot_images(figure, layout: DatasetLayout, key: str, episodes: list[int]) -> None:
    features = layout.features
    state = features.get("observation.state")
    with_path = state is not None and tuple(state.get("shape", ())) == (2,)
    with_label = "label" in features and tuple(features["label"].get("shape", ())) == (1,)
    columns = [key] + (["observation.state"] if with_path else []) \
        + (["label"] if with_label else [])
    cols = min(len(episodes), 8)
    rows = math.ceil(len(episodes) / cols)
    figure.set_size_inches(1.7 * cols + 0.4, 1.9 * rows + 0.6)
    axes = figure.subplots(rows, cols, squeeze=False)
    for ax in axes.flat:
        ax.set_axis_off()
    for ax, episode in zip(axes.flat, iter_episodes(layout, columns, episodes), strict=False):
        image = episode_feature(layout, episode, key, count=1)[0]
        ax.imshow(image[..., 0] if image.shape[-1] == 1 else image,
                  cmap="gray" if image.shape[-1] == 1 else None, interpolation="nearest")
        title = f"ep {episode.episode_index}"
        if with_path:
            path = feature_frames(episode.table["observation.state"], state)
            ax.plot(path[:, 0], path[:, 1], color="tab:red", linewidth=1.0)
            ax.plot(path[:1, 0], path[:1, 1], "o", color="tab:green", markersize=3)
            ax.set_xlim(-0.5, image.shape[1] - 0.5)
            ax.set_ylim(image.shape[0] - 0.5, -0.5)  # rows grow downwards, as in imshow
        if with_label:
            title += f": {int(episode.table['label'][0].as_py())}"
        elif episode.tasks:
            title += "\n" + _wrapped(episode.tasks[0], GRID_TITLE_CHARS)
        ax.set_title(title, fontsize=8)
    what = "pen paths (red, start green) on the images" if with_path else "first frames"
    figure.suptitle(f"{layout.root.name}: {what}", fontsize=10)


def _plot_curves(figure, layout: DatasetLayout, keys: list[str], episodes: list[int],
                 data: Mapping[int, StoredEpisode]) -> list:
    """One subplot of ``figure`` (a figure or subfigure) per feature of ``keys``; the axes."""
    from matplotlib.ticker import MaxNLocator

    features = layout.features
    axes = figure.subplots(len(keys), 1, squeeze=False)[:, 0]
    for ax, key in zip(axes, keys, strict=True):
        names = features[key].get("names")
        for number, position in enumerate(episodes):
            episode = data[position]
            values = feature_frames(episode.table[key], features[key]).astype(np.float64)
            for dim in range(values.shape[1]):
                label = None
                if number == 0:
                    label = names[dim] if isinstance(names, list) and dim < len(names) \
                        else f"{key}[{dim}]"
                ax.plot(np.arange(len(values)), values[:, dim], STYLES[number % len(STYLES)],
                        color=f"C{dim % 10}", linewidth=1.0, label=label)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("frame index")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        if features[key]["shape"][0] <= 10:
            ax.legend(fontsize=6, loc="upper right", ncol=min(features[key]["shape"][0], 5))
    return list(axes)


def _episodes_text(data: Mapping[int, StoredEpisode], episodes: list[int]) -> str:
    return ", ".join(f"{data[p].episode_index} ({STYLE_NAMES[i % len(STYLES)]})"
                     for i, p in enumerate(episodes))


def _plot_robot(figure, layout: DatasetLayout, episodes: list[int],
                image_key: str | None) -> None:
    """Curves of the vector features, under a row of first frames when there is a camera."""
    keys = _curve_keys(layout.features)
    if not keys and image_key is None:
        raise NdpError(f"{layout.root} has no vector features to plot")
    columns = keys + ([image_key] if image_key else [])
    data = {e.position: e for e in iter_episodes(layout, columns, episodes)}
    tasks = [t for p in episodes for t in data[p].tasks]
    title = f"{layout.root.name}: episodes {_episodes_text(data, episodes)}"
    task_text = _tasks_text(tasks, SUPTITLE_CHARS)
    title_lines = 1 + (task_text.count("\n") + 1 if task_text else 0)
    curves_height = 2.4 * len(keys)
    frames_height = 2.6 if image_key else 0.0
    figure.set_size_inches(FIGURE_WIDTH_IN, curves_height + frames_height + 0.25 * title_lines
                           + 0.4)
    figure.suptitle(title + (f"\n{task_text}" if task_text else ""), fontsize=10)
    if image_key is None:
        _plot_curves(figure, layout, keys, episodes, data)
        return
    if keys:
        top, bottom = figure.subfigures(2, 1, height_ratios=[frames_height, curves_height])
    else:
        top, bottom = figure, None
    frame_axes = top.subplots(1, len(episodes), squeeze=False)[0]
    for number, (ax, position) in enumerate(zip(frame_axes, episodes, strict=True)):
        episode = data[position]
        image = episode_feature(layout, episode, image_key, count=1)[0]
        ax.imshow(image[..., 0] if image.shape[-1] == 1 else image,
                  cmap="gray" if image.shape[-1] == 1 else None, interpolation="nearest")
        ax.set_axis_off()
        ax.set_title(f"episode {episode.episode_index} ({STYLE_NAMES[number % len(STYLES)]}), "
                     f"frame 0", fontsize=8)
    if bottom is not None:
        _plot_curves(bottom, layout, keys, episodes, data)


def dataset_figure(root: str | Path, episodes: str | Sequence[int] | None = None):
    """The :class:`matplotlib.figure.Figure` :func:`plot_dataset` saves (see there).

    Raises:
        NdpError: for a dataset without episodes or anything to draw, or bad ``episodes``.
    """
    layout = read_layout(root)
    if layout.num_episodes == 0:
        raise NdpError(f"{layout.root} has no episodes to plot")
    image_key = _image_key(layout.features)
    digits = _is_digit_like(layout.features)
    default = 16 if digits else 3
    if isinstance(episodes, str) or episodes is None:
        chosen = parse_episodes(episodes, layout.num_episodes, default)
    else:
        chosen = parse_episodes(",".join(str(int(e)) for e in episodes), layout.num_episodes,
                                default)
    if not digits and len(chosen) > len(STYLES):
        raise NdpError(f"at most {len(STYLES)} episodes fit in a curve plot, got {len(chosen)}")
    from matplotlib.figure import Figure

    figure = Figure(dpi=100, layout="constrained")
    if digits:
        _plot_images(figure, layout, image_key, chosen)
    else:
        _plot_robot(figure, layout, chosen, image_key)
    return figure


def plot_dataset(root: str | Path, out_png: str | Path, episodes: str | Sequence[int] | None = None,
                 overwrite: bool = False) -> Path:
    """Plot a few episodes of a dataset into a PNG (written atomically).

    Digit datasets (an image feature with a 2-D pen path ``observation.state`` or a
    ``label``): a grid of first frames, with the pen path (``x`` = column, ``y`` = row in px)
    drawn on top and the ``label`` in the titles. Robot datasets: one subplot per vector
    feature (state and action first, at most 6), one line per dimension (colour) and episode
    (line style), under a row of the episodes' first frames when the dataset has a camera
    (an image or video feature). Task strings are shown whole, wrapped onto several lines.

    Args:
        root: the dataset.
        out_png: the PNG to write.
        episodes: episode positions (or ``"0,3,5"`` / ``"0:8"``); default the first 16 for
            digits, 3 for robot datasets (at most 4).
        overwrite: replace an existing ``out_png``.

    Returns:
        The PNG path.
    """
    figure = dataset_figure(root, episodes)
    out = Path(out_png)
    with atomic_output(out, overwrite=overwrite, kind=FILE, inputs=[root]) as tmp:
        figure.savefig(tmp, format="png")
    return out
