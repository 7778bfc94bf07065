"""``ndp-il dataset plot``: a PNG of a few episodes.

Digit images with their pen paths, or the observation/action curves of robot episodes, drawn
on a :class:`matplotlib.figure.Figure`.

Notation (episodes, frames, features) as in :mod:`ndp_il.data.episodes`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ndp_il.atomic import FILE, atomic_output
from ndp_il.data.episodes import (
    DEFAULT_KEYS,
    FLOAT_DTYPES,
    episode_feature,
    feature_frames,
    iter_episodes,
)
from ndp_il.data.reader import (
    DatasetLayout,
    parse_range,
    read_layout,
)
from ndp_il.errors import NdpError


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


def _is_digit_like(features: Mapping[str, dict]) -> str | None:
    """The image (or video) feature to draw as a grid, if the dataset has one."""
    images = [k for k, ft in features.items() if ft.get("dtype") in ("image", "video")]
    if not images:
        return None
    return "observation.image" if "observation.image" in images else images[0]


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
            title += f": {episode.tasks[0][:18]}"
        ax.set_title(title, fontsize=8)
    what = "pen paths (red, start green) on the images" if with_path else "first frames"
    figure.suptitle(f"{layout.root.name}: {what}", fontsize=10)


def _plot_curves(figure, layout: DatasetLayout, episodes: list[int]) -> None:
    from matplotlib.ticker import MaxNLocator

    features = layout.features
    keys = [k for k, ft in features.items() if k not in DEFAULT_KEYS
            and ft.get("dtype") in (*FLOAT_DTYPES, "int64", "int32", "bool")
            and len(ft.get("shape", ())) == 1]
    preferred = [k for k in ("observation.state", "action") if k in keys]
    keys = (preferred + [k for k in keys if k not in preferred])[:6]
    if not keys:
        raise NdpError(f"{layout.root} has no vector features to plot")
    figure.set_size_inches(9, 2.4 * len(keys) + 0.6)
    axes = figure.subplots(len(keys), 1, squeeze=False)[:, 0]
    styles = ["-", "--", ":", "-."]
    data = {e.position: e for e in iter_episodes(layout, keys, episodes)}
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
                ax.plot(np.arange(len(values)), values[:, dim], styles[number % len(styles)],
                        color=f"C{dim % 10}", linewidth=1.0, label=label)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("frame index")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        if features[key]["shape"][0] <= 10:
            ax.legend(fontsize=6, loc="upper right", ncol=min(features[key]["shape"][0], 5))
    shown = ", ".join(f"{data[p].episode_index} ({styles[i % len(styles)]})"
                      for i, p in enumerate(episodes))
    figure.suptitle(f"{layout.root.name}: episodes {shown}", fontsize=10)


def plot_dataset(root: str | Path, out_png: str | Path, episodes: str | Sequence[int] | None = None,
                 overwrite: bool = False) -> Path:
    """Plot a few episodes of a dataset into a PNG (written atomically).

    Datasets with an image or video feature (digits, camera streams): a grid of first frames,
    with the pen path ``observation.state`` (``x`` = column, ``y`` = row in px) drawn on top
    when it is 2-D and the ``label`` in the titles. Otherwise (robot datasets without a
    camera): one subplot per vector feature (state and action first), one line per dimension
    (colour) and episode (line style).

    Args:
        root: the dataset.
        out_png: the PNG to write.
        episodes: episode positions (or ``"0,3,5"`` / ``"0:8"``); default the first 16 for
            images, 3 for curves.
        overwrite: replace an existing ``out_png``.

    Returns:
        The PNG path.
    """
    layout = read_layout(root)
    if layout.num_episodes == 0:
        raise NdpError(f"{layout.root} has no episodes to plot")
    image_key = _is_digit_like(layout.features)
    default = 16 if image_key else 3
    if isinstance(episodes, str) or episodes is None:
        chosen = parse_episodes(episodes, layout.num_episodes, default)
    else:
        chosen = parse_episodes(",".join(str(int(e)) for e in episodes), layout.num_episodes,
                                default)
    if image_key is None and len(chosen) > 4:
        raise NdpError(f"at most 4 episodes fit in a curve plot, got {len(chosen)}")
    from matplotlib.figure import Figure

    figure = Figure(dpi=100, layout="constrained")
    if image_key:
        _plot_images(figure, layout, image_key, chosen)
    else:
        _plot_curves(figure, layout, chosen)
    out = Path(out_png)
    with atomic_output(out, overwrite=overwrite, kind=FILE, inputs=[root]) as tmp:
        figure.savefig(tmp, format="png")
    return out
