"""``ndp-il dataset info``: a dataset summarised.

Episodes, frames, fps, features (with the codec of ``video`` features), tasks, splits, data and
video files, and compact statistics (``meta/stats.json``). What is reported is what is on
disk: a dataset whose episode table refers to a data or video file that is missing is refused
in one line naming the file, as ``ndp-il dataset validate`` names it (exit 2 in the CLI).

Notation (episodes, frames, features) as in :mod:`ndp_il.data.episodes`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ndp_il.core.errors import NdpError
from ndp_il.data.episodes import (
    DEFAULT_KEYS,
    STATS_FILE,
    first_line,
    read_project_meta,
    read_tasks,
)
from ndp_il.data.reader import (
    INFO_FILE,
    DatasetLayout,
    parse_range,
    read_layout,
)


def _compact_stats(stats: Mapping) -> dict[str, list[float]]:
    out = {}
    for key in ("mean", "std", "min", "max"):
        if key in stats:
            out[key] = [float(v) for v in np.asarray(stats[key], dtype=np.float64).reshape(-1)]
    return out


def check_video_files(layout: DatasetLayout) -> None:
    """Raise :class:`NdpError` naming the video files the episode table refers to that are missing.

    :func:`~ndp_il.data.reader.read_layout` refuses a missing data file the same way; the
    message is that of ``ndp-il dataset validate`` (which lists every problem).
    """
    missing = []
    for key in layout.video_keys:
        files: dict[tuple[int, int], list[int]] = {}
        for episode, chunk, file in zip(
                layout.episodes["episode_index"].to_pylist(),
                layout.episodes[f"videos/{key}/chunk_index"].to_pylist(),
                layout.episodes[f"videos/{key}/file_index"].to_pylist(), strict=True):
            files.setdefault((int(chunk), int(file)), []).append(int(episode))
        for (chunk, file), episodes in sorted(files.items()):
            try:
                rel = layout.info["video_path"].format(video_key=key, chunk_index=chunk,
                                                       file_index=file)
            except (KeyError, IndexError, ValueError) as err:
                raise NdpError(f"{layout.root}: {INFO_FILE} video_path "
                               f"{layout.info['video_path']!r} cannot be formatted: "
                               f"{first_line(err)}") from None
            if not (layout.root / rel).is_file():
                missing.append(f"video file {rel} is missing (episodes {episodes[0]}.."
                               f"{episodes[-1]})")
    if missing:
        more = f"; and {len(missing) - 1} more missing video file(s)" if len(missing) > 1 else ""
        raise NdpError(f"{layout.root}: {missing[0]}{more} (ndp-il dataset validate lists "
                       f"every problem)")


def dataset_info(root: str | Path) -> dict:
    """Summarise a dataset.

    Returns:
        ``root, codebase_version, episodes, frames, episode_length (min/max/mean), fps,
        robot_type, features ({name: {dtype, shape, names}}, video features also ``video``:
        lerobot's ``info`` of the stream, codec, pix_fmt, ...), tasks ({count, first}), splits,
        stats ({feature: {mean, std, min, max}} as flat lists), data_files, video_files,
        size_bytes`` and ``project`` (the content of ``meta/ndp_il.json`` or None).

    Raises:
        NdpError: when ``root`` is not a readable LeRobot v3.0 dataset, or a data or video
            file its episode table refers to is missing (what is reported is what is on disk).
    """
    layout = read_layout(root)
    check_video_files(layout)
    info = layout.info
    lengths = layout.episodes["length"].to_numpy()
    tasks = read_tasks(layout.root)
    stats_path = layout.root / STATS_FILE
    stats = {}
    if stats_path.is_file():
        try:
            raw = json.loads(stats_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise NdpError(f"{stats_path} is not valid JSON: {err}") from None
        stats = {name: _compact_stats(value) for name, value in raw.items()
                 if isinstance(value, dict)}
    size = sum(p.stat().st_size for p in layout.root.rglob("*") if p.is_file())
    video_files = sum(len({(c, f) for c, f in zip(
        layout.episodes[f"videos/{key}/chunk_index"].to_pylist(),
        layout.episodes[f"videos/{key}/file_index"].to_pylist(), strict=True)})
        for key in layout.video_keys)
    features = {}
    for name, ft in layout.features.items():
        features[name] = {"dtype": ft.get("dtype"), "shape": list(ft.get("shape", [])),
                          "names": ft.get("names")}
        if ft.get("dtype") == "video":
            features[name]["video"] = dict(ft.get("info") or {})
    return {
        "root": str(layout.root),
        "codebase_version": info.get("codebase_version"),
        "episodes": layout.num_episodes,
        "frames": int(info.get("total_frames", int(lengths.sum()))),
        "episode_length": ({"min": int(lengths.min()), "max": int(lengths.max()),
                            "mean": float(lengths.mean())} if len(lengths) else None),
        "fps": info.get("fps"),
        "robot_type": info.get("robot_type"),
        "features": features,
        "tasks": {"count": len(tasks), "first": tasks[:5]},
        "splits": dict(info.get("splits") or {}),
        "stats": stats,
        "data_files": len(layout.data_files),
        "video_files": video_files,
        "size_bytes": size,
        "project": read_project_meta(layout.root),
    }


def _numbers(values: Sequence[float], limit: int = 8) -> str:
    shown = ", ".join(f"{v:.4g}" for v in values[:limit])
    return f"[{shown}{', ...' if len(values) > limit else ''}]"


def render_info(summary: Mapping) -> str:
    """A few lines of text for :func:`dataset_info`'s result (what ``dataset info`` prints)."""
    lengths = summary["episode_length"]
    length_text = (f"{lengths['min']}..{lengths['max']} frames per episode, mean "
                   f"{lengths['mean']:.1f}" if lengths else "no episodes")
    size_mb = summary["size_bytes"] / 1e6
    videos = summary.get("video_files") or 0
    video_text = f" and {videos} video file(s)" if videos else ""
    lines = [
        f"{summary['root']}: LeRobot {summary['codebase_version']} dataset, "
        f"{size_mb:.1f} MB in {summary['data_files']} data file(s){video_text}",
        f"  {summary['episodes']} episodes, {summary['frames']} frames ({length_text}), "
        f"fps {summary['fps']}, robot_type {summary['robot_type']}",
    ]
    splits = summary["splits"]
    if splits:
        parts = []
        for name, text in splits.items():
            try:
                span = parse_range(str(text))
                parts.append(f"{name} {text} ({len(span)} episodes)")
            except NdpError:
                parts.append(f"{name} {text!r}")
        lines.append("  splits: " + ", ".join(parts))
    tasks = summary["tasks"]
    more = ", ..." if tasks["count"] > len(tasks["first"]) else ""
    lines.append(f"  tasks: {tasks['count']}: " + ", ".join(repr(t) for t in tasks["first"])
                 + more)
    lines.append("  features:")
    width = max((len(name) for name in summary["features"]), default=0)
    for name, ft in summary["features"].items():
        names = ft["names"]
        names_text = f"  names {names}" if names else ""
        if isinstance(names, list) and len(names) > 8:
            names_text = f"  names [{', '.join(map(str, names[:8]))}, ...]"
        video = ft.get("video")
        if video:
            names_text = (f"  {video.get('video.codec', '?')} {video.get('video.pix_fmt', '?')}"
                          f" {video.get('video.fps', '?')} fps{names_text}")
        lines.append(f"    {name:<{width}}  {ft['dtype']:<8} {tuple(ft['shape'])!s:<14}"
                     f"{names_text}".rstrip())
        stats = summary["stats"].get(name)
        if stats and name not in DEFAULT_KEYS:
            lines.append(" " * (width + 6) + "  ".join(f"{key} {_numbers(values)}"
                                                      for key, values in stats.items()))
    project = summary.get("project")
    if project:
        lines.append(f"  meta/ndp_il.json: kind {project.get('kind')!r}")
    return "\n".join(lines)


def render_stats(root: str | Path) -> str:
    """What ``ndp-il dataset stats PATH`` prints: the stored statistics and their warnings.

    One line per feature of ``info.json`` (its ``count`` and compact ``mean``, ``std``,
    ``min``, ``max``; features without statistics say so), then one ``warning:`` line per
    implausible image statistic (:func:`ndp_il.data.stats.stats_warnings`).
    """
    from ndp_il.data.stats import read_stats, stats_warnings

    layout = read_layout(root)
    stats = read_stats(layout.root)
    features = {k: ft for k, ft in layout.features.items() if ft.get("dtype") != "string"}
    lines = [f"{layout.root}: {STATS_FILE}: statistics of "
             f"{sum(k in stats for k in features)} of {len(features)} features"]
    width = max((len(name) for name in features), default=0)
    for name in features:
        entry = stats.get(name)
        if not isinstance(entry, dict):
            lines.append(f"  {name:<{width}}  no statistics")
            continue
        count = entry.get("count")
        count_text = f"count {count[0] if isinstance(count, list) and count else count}"
        try:
            compact = _compact_stats(entry)
        except (TypeError, ValueError):
            lines.append(f"  {name:<{width}}  {count_text}  (not numeric)")
            continue
        lines.append(f"  {name:<{width}}  {count_text}  " + "  ".join(
            f"{key} {_numbers(values)}" for key, values in compact.items()))
    lines += [f"  warning: {line}" for line in stats_warnings(layout.features, stats)]
    return "\n".join(lines)
