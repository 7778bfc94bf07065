"""Start-up cost of ndp-il's child processes: the dataset writer and the episode workers.

Measures, in one process, medians over ``--repeats``:

- ``writer``: :class:`~ndp_il.data.writer_process.BackgroundWriter` started on a flushed
  empty dataset, one episode sent, flushed and finished: the seconds until the dataset is
  complete (the writer's start, its first reply and its end);
- ``pool``: :func:`~ndp_il.envs.runner.run_episodes` of the scripted Pick teacher with
  ``--workers`` processes on as many one-step episodes: the seconds from the call to the last
  result (workers started, policy built, one step each, workers stopped);
- ``collect``: :func:`~ndp_il.collection.collect.collect` of 2 five-step Pick episodes of the
  scripted teacher in this process, with the background writer: what a user's small
  collection pays (``collect`` starts the fork server first, so that its imports overlap the
  set-up of the dataset and the env).

The first run of each (``cold``) is reported apart from the later ones (``warm``): with a fork
server the first start pays for the server and its imports, the later ones reuse it. Runs
against any checkout with these functions (``PYTHONPATH=<checkout>``), so the fork of the code
before the change and the fork server of the code after it are compared on one machine. One
torch thread.

    python tools/bench_children.py --repeats 10 --json out.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
    "action": {"dtype": "float32", "shape": (2,), "names": None},
}


def writer_run(root: Path) -> float:
    """Seconds for a background writer's start, one episode, a flush and its end."""
    from ndp_il.data.writer import LeRobotWriter
    from ndp_il.data.writer_process import BackgroundWriter

    base = LeRobotWriter.create(root, fps=20, features=FEATURES)
    base.flush()
    episode = {"observation.state": np.zeros((10, 3), np.float32),
               "action": np.zeros((10, 2), np.float32)}
    began = time.perf_counter()
    sink = BackgroundWriter(base)
    sink.add_episode(episode, "t")
    sink.flush()
    sink.finalize()
    return time.perf_counter() - began


def pool_run(workers: int) -> float:
    """Seconds for ``workers`` episode workers to run one one-step episode each."""
    from ndp_il.envs.runner import RunOptions, ScriptedSource, run_episodes

    began = time.perf_counter()
    run_episodes(ScriptedSource("pick"), list(range(workers)), workers=workers,
                 options=RunOptions(max_steps=1))
    return time.perf_counter() - began


def collect_run(root: Path) -> float:
    """Seconds for a 2-episode, 5-step collection with the background writer."""
    from ndp_il.collection.collect import collect
    from ndp_il.envs.runner import ScriptedSource

    began = time.perf_counter()
    collect("pick", root, 2, ScriptedSource("pick"), seed=0, max_steps=5, progress=False)
    return time.perf_counter() - began


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    import torch

    import ndp_il

    torch.set_num_threads(1)
    times: dict[str, list[float]] = {"collect": [], "writer": [], "pool": []}
    with tempfile.TemporaryDirectory() as scratch:
        for repeat in range(args.repeats):
            times["collect"].append(collect_run(Path(scratch) / f"c{repeat}"))
            times["writer"].append(writer_run(Path(scratch) / f"ds{repeat}"))
            times["pool"].append(pool_run(args.workers))
    summary = {"code": str(Path(ndp_il.__file__).parent), "workers": args.workers,
               "repeats": args.repeats}
    for kind, values in times.items():
        summary[kind] = {"cold_s": round(values[0], 3),
                         "warm_median_s": round(statistics.median(values[1:]), 3),
                         "warm_min_s": round(min(values[1:]), 3),
                         "warm_max_s": round(max(values[1:]), 3)}
        print(f"{kind}: cold {values[0]:.2f} s, warm median {statistics.median(values[1:]):.2f} s "
              f"(min {min(values[1:]):.2f}, max {max(values[1:]):.2f}) over "
              f"{len(values) - 1} runs")
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
