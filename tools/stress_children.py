"""Stress: collect and eval with workers, again and again, beside busy threads; count hangs.

The fault this looks for: a child process forked while another thread of the parent held a
lock (stderr's buffer lock, a logging handler's) inherits that lock held and hangs when it
needs it (a Meta-World worker printing its first warning, a child that logs). The busy
threads here write to stderr, log and compute without pause, as a progress bar, a logging
program and torch's pools would. Each run is

- ``collect`` of ``--episodes`` Push episodes (the scripted teacher) with ``--workers``
  episode workers and the background dataset writer, into a fresh folder, and
- ``run_episodes`` of the same teacher on as many seeds with ``--workers`` workers,

each in a thread with a bound (``--bound`` seconds): a run past it counts as a hang (the hung
thread is left behind; its children end with this process). Prints, per kind, the runs, the
hangs, the errors and the median seconds per run; ``--json`` writes them too.

Runs against any checkout of ndp-il with these two functions (``PYTHONPATH=<checkout>``), so
the same stress measures the code before and after a change. Uses one torch thread.

    python tools/stress_children.py --runs 50 --seed 0
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def busy_threads(stop: threading.Event, seed: int) -> list[threading.Thread]:
    """Threads that hold stderr's lock, a logging handler's lock and numpy's pools often."""
    log = logging.getLogger("stress")
    log.addHandler(logging.StreamHandler(sys.stderr))
    log.propagate = False
    rng = np.random.default_rng(seed)

    pause = 0.0005  # thousands of lock holds a second, without taking a whole core each

    def write() -> None:
        while not stop.is_set():
            sys.stderr.write("progress " * 50 + "\r")
            time.sleep(pause)

    def logs() -> None:
        while not stop.is_set():
            log.warning("busy %d", 1)
            time.sleep(pause)

    def compute() -> None:
        a = rng.normal(size=(200, 200))
        while not stop.is_set():
            a = np.tanh(a @ a.T / 200)
            time.sleep(pause)

    threads = [threading.Thread(target=f, daemon=True, name=f.__name__)
               for f in (write, logs, compute)]
    for thread in threads:
        thread.start()
    return threads


def bounded(seconds: float, work, stacks=None) -> tuple[str, float]:
    """``("ok" | "hang" | "error: ...", seconds)`` of ``work()`` run in a thread.

    A hung run's stack goes to ``stacks`` (a text file) when given.
    """
    box: dict[str, str] = {}

    def run() -> None:
        try:
            work()
            box["outcome"] = "ok"
        except BaseException as err:  # noqa: BLE001 - counted and reported
            box["outcome"] = f"error: {type(err).__name__}: {str(err).splitlines()[:1]}"

    began = time.perf_counter()
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive() and stacks is not None:  # where it waits
        import traceback

        frame = sys._current_frames().get(thread.ident)
        stacks.write("".join(traceback.format_stack(frame)) + "\n")
    return (box.get("outcome", "hang") if not thread.is_alive() else "hang",
            time.perf_counter() - began)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=20)
    parser.add_argument("--bound", type=float, default=120.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)

    import torch

    from ndp_il.collection.collect import collect
    from ndp_il.envs.runner import RunOptions, ScriptedSource, run_episodes

    torch.set_num_threads(1)
    report = os.fdopen(os.dup(1), "w", buffering=1)
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)  # the busy threads' output (and the children's) goes nowhere
    stop = threading.Event()
    busy_threads(stop, args.seed)
    outcomes: dict[str, list[tuple[str, float]]] = {"collect": [], "eval": []}
    source = ScriptedSource("push")
    with tempfile.TemporaryDirectory() as scratch:
        for run in range(args.runs):
            seed = args.seed + 1000 * run
            outcomes["collect"].append(bounded(args.bound, lambda seed=seed, run=run: collect(
                "push", Path(scratch) / f"ds{run}", args.episodes, source, seed=seed,
                max_steps=args.max_steps, workers=args.workers, progress=False,
                background_writer=True), report))
            outcomes["eval"].append(bounded(args.bound, lambda seed=seed: run_episodes(
                source, [seed + i for i in range(args.episodes)], workers=args.workers,
                options=RunOptions(max_steps=args.max_steps)), report))
            report.write(f"run {run + 1}/{args.runs}: collect {outcomes['collect'][-1][0]}, "
                         f"eval {outcomes['eval'][-1][0]}\n")
    stop.set()
    summary = {}
    for kind, results in outcomes.items():
        summary[kind] = {
            "runs": len(results), "hangs": sum(o == "hang" for o, _ in results),
            "errors": sorted({o for o, _ in results if o.startswith("error")}),
            "median_s": statistics.median(s for o, s in results if o != "hang")
            if any(o != "hang" for o, _ in results) else None}
        report.write(f"{kind}: {summary[kind]['runs']} runs, {summary[kind]['hangs']} hangs, "
                     f"{len(summary[kind]['errors'])} kinds of error, median "
                     f"{summary[kind]['median_s']} s per run\n")
    summary["settings"] = vars(args) | {"json": str(args.json)}
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    report.flush()
    os._exit(0)  # hung threads (and their children) end with the process


if __name__ == "__main__":
    sys.exit(main())
