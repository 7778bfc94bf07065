"""Join collected datasets (the shards of ``collect --shard I/N``) into one: ``dataset merge``.

Notation: sources ``D_1 .. D_k``, each an ``ndp-il collect`` dataset whose episodes were reset
with seeds from its range ``[seed, seed + next_attempt)`` (``meta/ndp_il.json``: ``seed`` is
the seed of its attempt 0, ``next_attempt`` the attempts it made); a shard's range lies in its
seed block (:mod:`ndp_il.collection.shards`).

What a merge does, in order, and why:

1. **Checks before anything is written** (each a one-line :class:`NdpError`): at least two
   sources, none named twice; each a finished ``ndp-il collect`` dataset (``meta/ndp_il.json``
   of kind robot, every episode it asked for present, the seeds it records equal to those in
   its data files) that passes :func:`~ndp_il.data.validate.validate_dataset` and that no
   ``collect`` is writing (its output lock is held for the whole merge, so none starts
   either); all of one task, fps, robot type, camera stream (none, or the same camera as the
   same ``image`` / ``video`` format), features (names, dtypes, shapes, entry names, video
   settings) and the collection options that shape an episode (``max_steps``,
   ``stop_after_success``, ``only_success``, DART's ``action_noise``); and **disjoint seed
   ranges**.
2. **Order**: the sources are passed to lerobot's ``aggregate_datasets`` sorted by their first
   seed. It concatenates whole datasets (data files, episode tables, videos) and cannot
   interleave episodes of two sources, so ranges that overlap or interleave are refused; with
   disjoint ranges, and each source in seed order (collect writes attempts in order), the
   merged episodes are in seed order.
3. **LeRobot's aggregate** (``lerobot.datasets.aggregate.aggregate_datasets``, lerobot 0.4.4)
   writes into the temporary folder of the guarded output path
   (:func:`~ndp_il.core.atomic.atomic_output`), its progress bars off, its ``datasets``
   cache (image features are read through ``datasets.Dataset.from_parquet``) inside that
   temporary folder. Its data files are pandas-written parquet (``list`` columns where our
   writer writes fixed-size lists; the values are the same).
4. **Index statistics**: ``aggregate_datasets`` keeps each source's statistics of ``index`` and
   ``episode_index`` as they were in the source (numbered from 0 in every shard), in the
   episode table and in ``stats.json``; the merge shifts them to the merged numbering (min,
   max, mean and quantiles move by the episode's offset, std does not), so every statistic
   equals a single collection's within float rounding (lerobot aggregates the rest, means
   and stds exactly, quantiles as count-weighted means, as our writer does).
   ``stats.json`` is rewritten in our fixed key order, so equal merges give equal bytes.
5. **Record** ``meta/ndp_il.json``: the common task and options, ``seed`` = the first source's
   first seed, ``next_attempt`` = the span up to the last source's last attempt (so
   ``[seed, seed + next_attempt)`` covers every seed behind the data, as for a collection),
   every episode's seed, and ``merge``: the sources (path, shard, seed range, episodes,
   attempts) and their seed ranges. A merged dataset is not resumable (resume a shard and
   merge again); it can itself be merged with further disjoint datasets.
6. **Validate** the result with ndp-il's validator, and check that the merged data hold the
   sources' episodes in order (episode seeds, frame counts); only then swap it in. A failure
   at any step leaves ``--out`` as it was.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import types
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ndp_il.core.atomic import (
    FOLDER,
    atomic_output,
    check_free_space,
    check_output,
    lock_output,
    replace_text,
)
from ndp_il.core.errors import NdpError, param
from ndp_il.core.inputs import peek_dataset

PROJECT_META = "meta/ndp_il.json"
STATS_FILE = "meta/stats.json"
CAMERA_PREFIX = "observation.images."
EPISODE_OPTIONS = ("max_steps", "stop_after_success", "only_success", "action_noise")
"""Recorded collection options that shape episodes: sources must agree on them."""
SHIFTED_STATS = {"episode_index": "episodes", "index": "frames"}
"""Statistics ``aggregate_datasets`` leaves numbered per source, and what shifts them."""


@dataclass
class _Source:
    """One dataset to merge, as read before anything is written."""

    root: Path
    info: dict
    meta: dict

    @property
    def first_seed(self) -> int:
        return int(self.meta["seed"])

    @property
    def end_seed(self) -> int:
        """One past the last seed it attempted."""
        return int(self.meta["seed"]) + int(self.meta["next_attempt"])

    @property
    def episodes(self) -> int:
        return int(self.info["total_episodes"])

    @property
    def frames(self) -> int:
        return int(self.info["total_frames"])

    @property
    def camera_key(self) -> str | None:
        return next((k for k in self.info["features"] if k.startswith(CAMERA_PREFIX)), None)

    def describe_seeds(self) -> str:
        return f"seeds {self.first_seed}..{self.end_seed - 1}"


def _read_source(path: str | os.PathLike) -> _Source:
    """A source, checked on its own: a finished, valid ``ndp-il collect`` dataset."""
    from ndp_il.data.episodes import read_project_meta
    from ndp_il.data.robot_dataset import check_demonstrations
    from ndp_il.data.validate import validate_dataset

    root = Path(path)
    info = peek_dataset(root)
    check_demonstrations(root, remedy="only collected robot datasets merge")
    meta = read_project_meta(root)
    needed = ("kind", "task", "seed", "next_attempt", "episode_seeds")
    if not isinstance(meta, dict) or meta.get("kind") != "robot" \
            or any(k not in meta for k in needed):
        raise NdpError(f"{root} was not written by `ndp-il collect` (no collection record in "
                       f"{PROJECT_META}); only collected datasets merge")
    problems = validate_dataset(root)
    if problems:
        raise NdpError(f"{root} is not a valid dataset ({problems[0]})")
    source = _Source(root, info, meta)
    seeds = [int(s) for s in meta["episode_seeds"]]
    wanted = int(meta.get("episodes", source.episodes))
    if len(seeds) != source.episodes or source.episodes < wanted:
        raise NdpError(f"{root} is not finished: {source.episodes} of its {wanted} episodes "
                       f"(continue it with `ndp-il collect --resume --out {root}`)")
    if source.episodes == 0:
        raise NdpError(f"{root} holds no episodes")
    on_disk = _episode_seeds_on_disk(root)
    if on_disk != seeds:
        raise NdpError(f"{root}: the episode seeds of its data files differ from those "
                       f"recorded in {PROJECT_META} (resume it with `ndp-il collect --resume`)")
    if any(b <= a for a, b in zip(seeds, seeds[1:], strict=False)) or seeds[0] < source.first_seed \
            or seeds[-1] >= source.end_seed:
        raise NdpError(f"{root}: its episode seeds are not in order within "
                       f"{source.describe_seeds()}")
    return source


def _episode_seeds_on_disk(root: Path) -> list[int]:
    """``episode_seed`` of every episode's first frame, in episode order."""
    from ndp_il.data.reader import read_columns, read_layout, vector_frames

    layout = read_layout(root)
    if "episode_seed" not in layout.features:
        raise NdpError(f"{root} has no episode_seed feature: not an `ndp-il collect` dataset")
    columns = read_columns(layout, ["episode_seed"])
    seeds = vector_frames(columns["episode_seed"], "int64").reshape(-1)
    starts = layout.episode_bounds()[:, 0]
    return [int(s) for s in seeds[starts]]


def _camera(source: _Source) -> str:
    key = source.camera_key
    if key is None:
        return "no camera stream"
    return f"camera {key.removeprefix(CAMERA_PREFIX)} as {source.info['features'][key]['dtype']}"


def _check_alike(first: _Source, other: _Source) -> None:
    """Refuse (one line) a source that does not match the first one."""
    a, b = first.root, other.root
    if first.meta["task"] != other.meta["task"]:
        raise NdpError(f"{a} holds task {first.meta['task']!r} but {b} task "
                       f"{other.meta['task']!r}: only shards of one task merge")
    if first.info.get("fps") != other.info.get("fps"):
        raise NdpError(f"{a} is at {first.info.get('fps')} fps but {b} at "
                       f"{other.info.get('fps')} fps")
    if first.info.get("robot_type") != other.info.get("robot_type"):
        raise NdpError(f"{a} is of robot type {first.info.get('robot_type')!r} but {b} of "
                       f"{other.info.get('robot_type')!r}")
    if _camera(first) != _camera(other):
        raise NdpError(f"{a} has {_camera(first)} but {b} {_camera(other)}: merge datasets "
                       f"collected with the same {param('video')} / {param('camera')} / "
                       f"{param('image_format')}")
    fa, fb = first.info["features"], other.info["features"]
    if set(fa) != set(fb):
        only_a, only_b = sorted(set(fa) - set(fb)), sorted(set(fb) - set(fa))
        raise NdpError(f"{a} and {b} have different features (only in the first: "
                       f"{only_a or 'none'}; only in the second: {only_b or 'none'})")
    for key in fa:
        if fa[key] != fb[key]:
            what = next((f for f in ("dtype", "shape", "names", "info")
                         if fa[key].get(f) != fb[key].get(f)), "definition")
            raise NdpError(f"feature {key!r} differs between {a} and {b} (its {what}: "
                           f"{fa[key].get(what)} vs {fb[key].get(what)})")
    for option in EPISODE_OPTIONS:
        if first.meta.get(option) != other.meta.get(option):
            raise NdpError(f"{a} was collected with {option} {first.meta.get(option)} but {b} "
                           f"with {other.meta.get(option)}")


def check_names(paths: Sequence[str | os.PathLike]) -> None:
    """Refuse fewer than two datasets, or one named twice (from the names alone).

    Raises:
        NdpError: As said.
    """
    if len(paths) < 2:
        raise NdpError(f"give at least two datasets to merge, got {len(paths)}")
    seen: dict[str, str] = {}
    for path in paths:
        resolved = os.path.realpath(os.path.abspath(path))
        if resolved in seen:
            raise NdpError(f"the datasets to merge name {seen[resolved]} twice")
        seen[resolved] = str(path)


def check_sources(paths: Sequence[str | os.PathLike]) -> list[_Source]:
    """Read and check the datasets to merge; sorted by first seed.

    Raises:
        NdpError: Fewer than two, one named twice, one that is not a finished, valid
            collection, two that do not match, or seed ranges that overlap.
    """
    check_names(paths)
    sources = [_read_source(p) for p in paths]
    for other in sources[1:]:
        _check_alike(sources[0], other)
    ordered = sorted(sources, key=lambda s: s.first_seed)
    for before, after in zip(ordered, ordered[1:], strict=False):
        if after.first_seed < before.end_seed:
            raise NdpError(f"{before.root} ({before.describe_seeds()}) and {after.root} "
                           f"({after.describe_seeds()}) overlap: a merge needs disjoint seed "
                           f"ranges (aggregate_datasets concatenates datasets and cannot "
                           f"interleave their episodes); collect the parts with "
                           f"{param('shard', 'I/N')}")
    return ordered


def _missing_shards(sources: Sequence[_Source]) -> list[str]:
    """Shards of one sharded collection that are not among ``sources`` (empty: none)."""
    records = [s.meta.get("shard") for s in sources]
    if not records or any(not isinstance(r, dict) for r in records):
        return []
    plan = {(r.get("count"), r.get("total_episodes"), r.get("base_seed"),
             r.get("attempts_per_episode")) for r in records}
    if len(plan) != 1:
        return []
    count = int(records[0]["count"])
    present = {int(r["index"]) for r in records}
    return [f"{i}/{count}" for i in range(count) if i not in present]


@contextlib.contextmanager
def _quiet_aggregate(cache: Path) -> Iterator[None]:
    """LeRobot's aggregate without its progress bars, its ``datasets`` cache in ``cache``."""
    import datasets.config
    import lerobot.datasets.aggregate as aggregate
    import tqdm

    saved = aggregate.tqdm, datasets.config.HF_DATASETS_CACHE
    aggregate.tqdm = types.SimpleNamespace(tqdm=functools.partial(tqdm.tqdm, disable=True))
    datasets.config.HF_DATASETS_CACHE = cache
    try:
        yield
    finally:
        aggregate.tqdm, datasets.config.HF_DATASETS_CACHE = saved


def _shift_episode_stats(root: Path, sources: Sequence[_Source]) -> None:
    """Renumber the per-episode ``index`` / ``episode_index`` statistics of the episode table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    offsets = {"episodes": np.cumsum([0] + [s.episodes for s in sources])[:-1],
               "frames": np.cumsum([0] + [s.frames for s in sources])[:-1]}
    counts = [s.episodes for s in sources]
    per_episode = {kind: np.repeat(values, counts) for kind, values in offsets.items()}
    row = 0
    for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(path)
        n = table.num_rows
        for key, kind in SHIFTED_STATS.items():
            shift = per_episode[kind][row:row + n]
            for name in table.column_names:
                stat = name.removeprefix(f"stats/{key}/")
                if not name.startswith(f"stats/{key}/") or stat in ("std", "count"):
                    continue
                column = table[name]
                values = [None if v is None else [x + int(d) if isinstance(x, int)
                                                  else x + float(d) for x in v]
                          for v, d in zip(column.to_pylist(), shift, strict=True)]
                index = table.column_names.index(name)
                table = table.set_column(index, table.schema.field(index),
                                         pa.array(values, type=column.type))
        pq.write_table(table, path)
        row += n


def _shifted_stats(sources: Sequence[_Source]) -> dict:
    """``stats.json``'s ``index`` / ``episode_index`` over the merged numbering."""
    from lerobot.datasets.compute_stats import aggregate_stats

    per_source = []
    episode_offset = frame_offset = 0
    for source in sources:
        stats = json.loads((source.root / STATS_FILE).read_text())
        shifted = {}
        for key, kind in SHIFTED_STATS.items():
            if key not in stats:
                continue
            offset = episode_offset if kind == "episodes" else frame_offset
            shifted[key] = {name: np.asarray(value)
                            + (0 if name in ("std", "count") else offset)
                            for name, value in stats[key].items()}
        per_source.append(shifted)
        episode_offset += source.episodes
        frame_offset += source.frames
    return aggregate_stats(per_source) if all(per_source) else {}


def _rewrite_stats(root: Path, sources: Sequence[_Source]) -> None:
    """Merged ``stats.json``: lerobot's aggregate, index statistics shifted, our key order."""
    from lerobot.datasets.utils import serialize_dict

    from ndp_il.data.writer import _json_text, ordered_stats

    stats = json.loads((root / STATS_FILE).read_text())
    for key, value in serialize_dict(_shifted_stats(sources)).items():
        stats[key] = {name: value[name] for name in stats.get(key, value) if name in value}
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    replace_text(root / STATS_FILE, _json_text(ordered_stats(stats, features)))


def _merged_meta(sources: Sequence[_Source]) -> dict:
    """``meta/ndp_il.json`` of the merge (see the module doc)."""
    first = sources[0].meta
    policies = sorted({str(s.meta.get("policy", "")) for s in sources})
    seeds = [int(x) for s in sources for x in s.meta["episode_seeds"]]
    ranges = [[s.first_seed, s.end_seed] for s in sources]
    meta = {"kind": "robot", "task": first["task"], "description": first.get("description"),
            "seed": ranges[0][0], "policy": " | ".join(policies),
            **{k: first.get(k) for k in EPISODE_OPTIONS},
            "camera": first.get("camera"), "image_format": first.get("image_format"),
            "episodes": len(seeds), "next_attempt": ranges[-1][1] - ranges[0][0],
            "episode_seeds": seeds,
            "attempts_succeeded": sum(int(s.meta.get("attempts_succeeded", 0))
                                      for s in sources)}
    meta["merge"] = {
        "sources": [{"path": str(s.root.resolve()),
                     "shard": (f"{s.meta['shard']['index']}/{s.meta['shard']['count']}"
                               if isinstance(s.meta.get("shard"), dict) else None),
                     "seeds": [s.first_seed, s.end_seed], "episodes": s.episodes,
                     "attempts": int(s.meta["next_attempt"])} for s in sources],
        "seed_ranges": ranges,
        "method": "lerobot.datasets.aggregate.aggregate_datasets, sources by first seed"}
    return meta


def _check_merged(root: Path, sources: Sequence[_Source], meta: dict) -> None:
    """The merged dataset validates and holds the sources' episodes in order."""
    from ndp_il.data.validate import validate_dataset

    problems = validate_dataset(root)
    if problems:
        raise NdpError(f"the merged dataset does not validate ({problems[0]}); nothing was "
                       f"written")
    info = json.loads((root / "meta" / "info.json").read_text())
    if info["total_frames"] != sum(s.frames for s in sources) \
            or _episode_seeds_on_disk(root) != meta["episode_seeds"]:
        raise NdpError("the merged dataset does not hold the sources' episodes in seed order; "
                       "nothing was written")


def merge_datasets(paths: Sequence[str | os.PathLike], out: str | os.PathLike, *,
                   overwrite: bool = False) -> dict:
    """Merge collected datasets (shards) into ``out`` with lerobot's ``aggregate_datasets``.

    Args:
        paths: The datasets, in any order (merged in the order of their first seed).
        out: The merged dataset's folder (the guarded output path: written beside it and
            swapped in whole).
        overwrite: Replace an existing ``out``.

    Returns:
        ``{"out", "episodes", "frames", "sources" (paths in merge order), "seed_ranges",
        "missing_shards"}``.

    Raises:
        NdpError: A refused source or output (nothing written), or a merge that does not
            validate (nothing written).
    """
    from lerobot.datasets.aggregate import aggregate_datasets

    out = Path(out)
    check_output(out, overwrite=overwrite, kind=FOLDER, inputs=[str(p) for p in paths])
    sources = check_sources(paths)
    with contextlib.ExitStack() as held:
        for source in sources:  # no collect continues a source while it is merged
            held.enter_context(lock_output(source.root, "dataset"))
        needed = sum(p.stat().st_size for s in sources for p in s.root.rglob("*")
                     if p.is_file())
        check_free_space(out, needed, "the merged dataset")
        meta = _merged_meta(sources)
        with atomic_output(out, overwrite=overwrite, kind=FOLDER,
                           inputs=[str(s.root) for s in sources]) as tmp:
            with _quiet_aggregate(tmp.parent / "datasets-cache"):
                aggregate_datasets([f"local/{s.root.name}" for s in sources],
                                   f"local/{out.name}", roots=[s.root for s in sources],
                                   aggr_root=tmp)
            _shift_episode_stats(tmp, sources)
            _rewrite_stats(tmp, sources)
            replace_text(tmp / PROJECT_META, json.dumps(meta, indent=2))
            _check_merged(tmp, sources, meta)
    return {"out": str(out), "episodes": len(meta["episode_seeds"]),
            "frames": sum(s.frames for s in sources),
            "sources": [str(s.root) for s in sources],
            "seed_ranges": meta["merge"]["seed_ranges"],
            "missing_shards": _missing_shards(sources)}
