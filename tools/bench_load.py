"""Benchmark LeRobotDataset reads of a camera dataset stored as PNG images vs as video.

Collects the same episodes twice into a temporary folder with ``ndp-il collect --task T
--episodes N --video --image-format png|video`` (the shipped expert, same seed), then times
``lerobot.datasets.lerobot_dataset.LeRobotDataset(..., video_backend="pyav")`` items with the
inputs a chunking policy asks for: ``delta_timestamps`` of ``--chunk`` steps of ``action``
(``0, 1/fps, ...``) plus the camera key at the current frame. Every repeat reads the same
``--items`` random indices (``--seed``) from both datasets, formats interleaved so that
machine noise hits both alike, and the script prints the medians over ``--repeats`` of the
items per second, the milliseconds per item and the ratio video / PNG.

Usage::

    python tools/bench_load.py [--task pick] [--episodes 3] [--chunk 10] [--items 60]
        [--repeats 3] [--seed 0] [--keep DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

FORMATS = ("png", "video")


def collect(task: str, episodes: int, seed: int, image_format: str, out: Path) -> None:
    """``ndp-il collect`` in a subprocess (its progress bar shows)."""
    command = [sys.executable, "-m", "ndp_il.cli", "collect", "--task", task, "--episodes",
               str(episodes), "--seed", str(seed), "--video", "--image-format", image_format,
               "--out", str(out)]
    print(f"$ ndp-il {' '.join(command[3:])}", flush=True)
    subprocess.run(command, check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})


def open_dataset(root: Path, chunk: int):
    """The dataset with an action chunk of ``chunk`` steps and the camera frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/bench", root=root)
    camera = next(k for k in meta.features if k.startswith("observation.images."))
    deltas = {"action": [t / meta.fps for t in range(chunk)], camera: [0.0]}
    dataset = LeRobotDataset("local/bench", root=root, delta_timestamps=deltas,
                             video_backend="pyav")
    dataset[0]  # warm-up: loads the parquet files (and, for video, the first decode)
    return dataset, camera


def items_per_s(dataset, indices: np.ndarray, bar) -> float:
    start = time.perf_counter()
    for index in indices:
        dataset[int(index)]
        bar.update(1)
    return len(indices) / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=10, help="action steps per item")
    parser.add_argument("--items", type=int, default=60, help="items read per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", default=None,
                        help="collect into this folder and keep it (reused if it holds both)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    folder = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-load-"))
    try:
        roots = {name: folder / f"{args.task}-{name}" for name in FORMATS}
        for name, root in roots.items():
            if not (root / "meta" / "info.json").is_file():
                collect(args.task, args.episodes, args.seed, name, root)
        datasets = {name: open_dataset(root, args.chunk) for name, root in roots.items()}
        frames = len(datasets["png"][0])
        indices = np.random.default_rng(args.seed).integers(0, frames, args.items)
        rates: dict[str, list[float]] = {name: [] for name in FORMATS}
        with tqdm(total=args.repeats * len(FORMATS) * args.items, desc="reading items",
                  unit="item") as bar:
            for _ in range(args.repeats):
                for name in FORMATS:
                    rates[name].append(items_per_s(datasets[name][0], indices, bar))
        sizes = {name: sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
                 for name, root in roots.items()}
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)
    result = {"task": args.task, "episodes": args.episodes, "frames": frames,
              "chunk": args.chunk, "items": args.items, "repeats": args.repeats,
              "seed": args.seed, "camera": datasets["png"][1]}
    for name in FORMATS:
        median = statistics.median(rates[name])
        result[f"{name}_items_per_s"] = median
        result[f"{name}_ms_per_item"] = 1000 / median
        result[f"{name}_size_mb"] = sizes[name] / 1e6
    result["video_over_png"] = result["video_items_per_s"] / result["png_items_per_s"]
    print(f"{args.task}: {args.episodes} episodes ({frames} frames), {args.items} items x "
          f"{args.repeats} repeats, action chunk {args.chunk} + {result['camera']}: "
          f"PNG {result['png_items_per_s']:.1f} items/s ({result['png_ms_per_item']:.0f} ms, "
          f"{result['png_size_mb']:.1f} MB), video {result['video_items_per_s']:.1f} items/s "
          f"({result['video_ms_per_item']:.0f} ms, {result['video_size_mb']:.1f} MB); "
          f"video / PNG = {result['video_over_png']:.1f}x")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
