"""Benchmark digit synthesis into a LeRobot dataset: our bulk writer vs lerobot's stock path.

Times ``write_digit_dataset`` for ``--num`` digits (default 12,000, the paper's set; target: at
most 5 minutes on the 2-core machine) and, for comparison, lerobot's own ``add_frame`` +
``save_episode`` on ``--stock-episodes`` of the same episodes, extrapolated to ``--num``.
Medians over ``--repeats`` for the stock per-episode cost.

Usage::

    python tools/bench_synth.py [--num 12000] [--stock-episodes 8] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from ndp_il.data.digit_dataset import (
    DIGIT_FEATURES,
    DIGIT_FPS,
    digit_episode,
    digit_task,
    write_digit_dataset,
)
from ndp_il.data.digits import synthesise


def stock_seconds_per_episode(episodes: int, folder: Path) -> float:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    batch = synthesise(episodes, seed=0)
    ds = LeRobotDataset.create("local/stock", fps=DIGIT_FPS, features=DIGIT_FEATURES,
                               root=folder / "stock", use_videos=False)
    times = []
    for image, trajectory, label in zip(batch["image"], batch["trajectory"], batch["label"],
                                        strict=True):
        frames = digit_episode(image, trajectory, int(label))
        start = time.perf_counter()
        for i in range(len(trajectory)):
            ds.add_frame({**{k: v[i] for k, v in frames.items()}, "task": digit_task(label)})
        ds.save_episode()
        times.append(time.perf_counter() - start)
    ds.finalize()
    return statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num", type=int, default=12_000)
    parser.add_argument("--stock-episodes", type=int, default=8)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    folder = Path(tempfile.mkdtemp(prefix="bench-synth-"))
    try:
        start = time.perf_counter()
        write_digit_dataset(folder / "fast", num=args.num, seed=0, progress=False)
        fast = time.perf_counter() - start
        size_mb = sum(p.stat().st_size for p in (folder / "fast").rglob("*") if p.is_file()) / 1e6
        stock = stock_seconds_per_episode(args.stock_episodes, folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    result = {
        "num": args.num,
        "fast_total_s": fast,
        "fast_ms_per_digit": 1e3 * fast / args.num,
        "stock_ms_per_digit": 1e3 * stock,
        "stock_estimated_total_s": stock * args.num,
        "stock_over_fast": stock * args.num / fast,
        "dataset_mb": size_mb,
        "target_s": 300,
        "target_met": fast <= 300,
    }
    verdict = "MET" if result["target_met"] else "MISSED"
    print(f"fast writer: {args.num} digits in {fast:.1f} s ({result['fast_ms_per_digit']:.1f} ms "
          f"each, {size_mb:.0f} MB); target <= 300 s: {verdict}")
    print(f"stock lerobot add_frame + save_episode: {1e3 * stock:.0f} ms per digit (median of "
          f"{args.stock_episodes}) -> {stock * args.num / 60:.0f} min for {args.num}; "
          f"stock / fast = {result['stock_over_fast']:.1f}x")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
