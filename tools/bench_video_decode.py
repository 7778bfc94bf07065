"""Benchmark LeRobotDataset video decoding with each video backend that works here.

Collects ``--episodes`` Pick episodes with ``ndp-il collect --video`` (the shipped expert, its
side camera as an AV1 ``video`` feature, lerobot 0.4.4's codec settings) into a temporary
folder (or uses ``--dataset``), then, for every backend that can run in this process
(``pyav`` always; ``torchcodec`` when it is installed and loads its FFmpeg libraries), opens
``LeRobotDataset(..., video_backend=B)`` and times reading the camera frame of ``--frames``
random items (``--seed``; the same indices for every backend). Backends alternate within each
of ``--repeats`` repeats so that machine noise hits them alike; the script prints the medians
of milliseconds per frame and frames per second, and the speed ratio torchcodec / PyAV. It
also checks that the backends decode the same pixels (mean absolute difference in 1/255).

The project's environment does not install torchcodec (see docs/datasets.md, "Reading video
datasets"); to measure it too, install it beside the environment and give it FFmpeg 4-8
shared libraries, e.g. on Debian 12 (as root)::

    apt-get install -y libavutil57 libavcodec59 libavformat59 libavdevice59 libavfilter8 \
        libswscale6 libswresample4
    uv pip install --python .venv/bin/python --target /tmp/tc torchcodec==0.10.0 --no-deps
    PYTHONPATH=/tmp/tc .venv/bin/python tools/bench_video_decode.py

Usage::

    python tools/bench_video_decode.py [--dataset DIR] [--episodes 4] [--frames 100]
        [--repeats 5] [--threads 1] [--seed 0] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def available_backends() -> list[str]:
    """``pyav``, plus ``torchcodec`` where it imports with its native libraries."""
    from ndp_il.data.backend import torchcodec_loads

    return ["pyav"] + (["torchcodec"] if torchcodec_loads() else [])


def collect_dataset(out: Path, episodes: int, seed: int) -> Path:
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert

    collect("pick", out, episodes, load_expert("pick").act, seed=seed, video=True,
            progress=False)
    return out


def open_dataset(root: Path, backend: str):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset("local/bench", root=root, video_backend=backend)
    camera = next(k for k, f in dataset.meta.features.items() if f["dtype"] == "video")
    dataset[0]  # warm-up: parquet files loaded, first decoder opened
    return dataset, camera


def time_frames(dataset, camera: str, indices: np.ndarray) -> float:
    """Seconds per frame for reading ``dataset[i][camera]`` for every index."""
    start = time.perf_counter()
    for index in indices:
        dataset[int(index)][camera]
    return (time.perf_counter() - start) / len(indices)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=None, help="a collected video dataset to read")
    parser.add_argument("--episodes", type=int, default=4, help="episodes to collect")
    parser.add_argument("--frames", type=int, default=100, help="frames read per repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    backends = available_backends()
    folder = None if args.dataset else Path(tempfile.mkdtemp(prefix="bench-video-decode-"))
    try:
        root = Path(args.dataset) if args.dataset else collect_dataset(
            folder / "pick", args.episodes, args.seed)
        datasets = {b: open_dataset(root, b) for b in backends}
        camera = datasets["pyav"][1]
        n = len(datasets["pyav"][0])
        indices = np.random.default_rng(args.seed).integers(0, n, args.frames)
        seconds: dict[str, list[float]] = {b: [] for b in backends}
        for repeat in range(args.repeats):
            for b in backends if repeat % 2 == 0 else backends[::-1]:
                seconds[b].append(time_frames(datasets[b][0], camera, indices))
        reference = [datasets["pyav"][0][int(i)][camera] for i in indices[:20]]
        difference = {b: float(np.mean([(datasets[b][0][int(i)][camera] - r).abs().mean()
                                        for i, r in zip(indices[:20], reference,
                                                        strict=True)]) * 255)
                      for b in backends}
    finally:
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)

    shape = tuple(datasets["pyav"][0].meta.features[camera]["shape"])
    result = {"frames_in_dataset": n, "camera": camera, "shape": shape,
              "frames": args.frames, "repeats": args.repeats, "threads": args.threads,
              "seed": args.seed, "backends": backends}
    for b in backends:
        median = statistics.median(seconds[b])
        result[f"{b}_ms_per_frame"] = 1000 * median
        result[f"{b}_frames_per_s"] = 1 / median
        result[f"{b}_mean_abs_diff_to_pyav_255"] = difference[b]
        print(f"{b:>10}: {1000 * median:6.2f} ms/frame, {1 / median:6.1f} frames/s "
              f"(median of {args.repeats}; runs {', '.join(f'{1000 * s:.2f}' for s in seconds[b])}"
              f" ms); pixels vs pyav {difference[b]:.3f}/255")
    if "torchcodec" in backends:
        ratio = result["pyav_ms_per_frame"] / result["torchcodec_ms_per_frame"]
        result["torchcodec_speedup_over_pyav"] = ratio
        print(f"torchcodec / pyav speed: {ratio:.2f}x")
    else:
        print("torchcodec is not available here: PyAV only")
    print(f"{n} frames of {camera} {shape}, {args.frames} random frames x {args.repeats} "
          f"repeats, {args.threads} torch thread(s)")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
