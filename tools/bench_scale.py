"""Scaling figures: parallel collection, merging shards, data-parallel training.

Parts (``--parts``, comma-separated):

- ``collect``: :func:`ndp_il.collection.collect.collect` with the shipped expert (an
  :class:`~ndp_il.collection.sources.ExpertSource`, as ``ndp-il collect`` runs it) and 1 vs 2
  worker processes (``--workers``), Pick and Push; steps/s = kept frames over the collection
  loop (worker start-up, the background writer and the final flush included, dataset creation
  excluded), the median of ``--repeats`` runs alternating 1 and 2 workers; the ratio; and the
  CPU time (user + system, of this process and its finished children: workers, writer) per
  kept step, which the load of a shared machine changes less than the rate. Torch
  runs one thread in every process (``torch.set_num_threads(1)`` here; the runner sets it in
  each worker). Each run checks that both worker counts wrote the same data files.
- ``merge``: ``ndp-il dataset merge`` of ``--shards`` shards of ``--shard-episodes`` Pick
  episodes each (``collect --episodes N*E --shard I/N``; collected once, then reused from
  ``OUT/shards``), each merge in a fresh process (``python -m ndp_il.cli dataset merge``):
  its wall time, the time of :func:`ndp_il.data.merge.merge_datasets` itself, the process's
  peak resident memory (``ru_maxrss`` from ``os.wait4``) and its resident memory once the
  imports are done (so the difference is the merge's own), medians over ``--repeats``.
- ``train``: ``ndp-il train --model ndp`` on a digit dataset (``--digits`` digits) and on
  Pick (``--pick-episodes`` expert episodes), batch 100, with 1 process and with 2 under
  ``accelerate launch --multi_gpu --num_processes 2`` (gloo on the CPU), one torch thread per
  process; samples/s = the samples of an epoch over the median epoch time after the first
  (start-up and checkpoint writes excluded), the median over ``--repeats`` runs alternating
  1 and 2 processes; the ratio. The datasets are made once under ``OUT/train_data``.

Usage::

    python tools/bench_scale.py [--parts collect,merge] [--out outputs/bench_scale]
        [--repeats 3] [--pick-episodes 100] [--push-episodes 60] [--shards 10]
        [--shard-episodes 100] [--json FILE]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

PARTS = ("collect", "merge", "train")

MERGE_SCRIPT = r"""
import json, resource, sys, time
import lerobot.datasets.aggregate  # noqa: F401 - the imports a merge needs, before timing
from ndp_il.data.merge import merge_datasets
imported = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
began = time.perf_counter()
merge_datasets(sys.argv[2:], sys.argv[1])
print(json.dumps({"merge_s": time.perf_counter() - began, "imported_kb": imported}))
"""


def _files(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _cpu_seconds() -> float:
    """User + system time of this process and its waited-for children."""
    import resource

    own, children = (resource.getrusage(who) for who in (resource.RUSAGE_SELF,
                                                          resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def bench_collect(out: Path, tasks: dict[str, int], repeats: int) -> dict:
    """Steps/s of ``collect`` with 1 and 2 workers per task (medians), and their ratio."""
    import torch

    from ndp_il.collection.collect import collect
    from ndp_il.collection.sources import ExpertSource

    torch.set_num_threads(1)
    results = {}
    for task, episodes in tasks.items():
        source = ExpertSource(task)
        source.load()  # loaded once, as the CLI does (forked workers inherit it)
        rates: dict[int, list[float]] = {1: [], 2: []}
        cpu: dict[int, list[float]] = {1: [], 2: []}
        for repeat in range(repeats):
            written = {}
            for workers in (1, 2):
                folder = out / "collect" / f"{task}-w{workers}"
                shutil.rmtree(folder, ignore_errors=True)
                began = _cpu_seconds()
                summary = collect(task, folder, episodes, source, seed=1000 * repeat,
                                  workers=workers, progress=False, policy_name="shipped")
                cpu[workers].append(1000 * (_cpu_seconds() - began) / summary["frames"])
                rates[workers].append(summary["steps_per_s"])
                written[workers] = _files(folder)
            if written[1] != written[2]:
                raise SystemExit(f"{task}: 1 and 2 workers wrote different files")
        one, two = statistics.median(rates[1]), statistics.median(rates[2])
        cpu_one, cpu_two = statistics.median(cpu[1]), statistics.median(cpu[2])
        results[task] = {"episodes": episodes, "frames": summary["frames"],
                         "steps_per_s": {"1": one, "2": two}, "ratio": two / one,
                         "cpu_ms_per_step": {"1": cpu_one, "2": cpu_two},
                         "runs": {str(k): v for k, v in rates.items()},
                         "cpu_runs": {str(k): v for k, v in cpu.items()}}
        print(f"collect {task}: {episodes} episodes ({summary['frames']} frames) x {repeats}: "
              f"1 worker {one:,.0f} steps/s, 2 workers {two:,.0f} steps/s, "
              f"ratio {two / one:.2f}; CPU {cpu_one:.2f} vs {cpu_two:.2f} ms per step, load "
              f"average {os.getloadavg()[0]:.1f}", flush=True)
    return results


def _shards(out: Path, shards: int, episodes: int) -> list[Path]:
    """The Pick shards, collected once (a finished shard folder is reused)."""
    folders = []
    for index in range(shards):
        folder = out / "shards" / f"pick-{index}-of-{shards}"
        meta = folder / "meta" / "ndp_il.json"
        done = meta.is_file() and len(json.loads(meta.read_text())["episode_seeds"]) == episodes
        if not done:
            command = [sys.executable, "-m", "ndp_il.cli", "collect", "--task", "pick",
                       "--episodes", str(shards * episodes), "--shard", f"{index}/{shards}",
                       "--out", str(folder), "--overwrite"]
            print("  " + " ".join(command[2:]), flush=True)
            done = subprocess.run(command, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"collecting {folder} failed: {done.stderr.strip()[-300:]}")
        folders.append(folder)
    return folders


def bench_merge(out: Path, shards: int, episodes: int, repeats: int) -> dict:
    """Wall time and peak memory of ``dataset merge`` of the shards, in fresh processes."""
    folders = _shards(out, shards, episodes)
    runs = []
    for _ in range(repeats):
        merged = out / "merged"
        shutil.rmtree(merged, ignore_errors=True)
        began = time.perf_counter()
        process = subprocess.Popen([sys.executable, "-c", MERGE_SCRIPT, str(merged),
                                    *map(str, folders)], stdout=subprocess.PIPE, text=True)
        text = process.stdout.read()  # one line, at the end
        _, status, usage = os.wait4(process.pid, 0)
        wall = time.perf_counter() - began
        process.returncode = os.waitstatus_to_exitcode(status)
        process.stdout.close()
        if process.returncode != 0:
            raise SystemExit(f"the merge failed (exit status {process.returncode})")
        inside = json.loads(text.strip().splitlines()[-1])
        runs.append({"wall_s": wall, "merge_s": inside["merge_s"],
                     "peak_rss_mb": usage.ru_maxrss / 1024,
                     "imported_rss_mb": inside["imported_kb"] / 1024})
    size = sum(p.stat().st_size for f in folders for p in f.rglob("*") if p.is_file())
    result = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    result.update(shards=shards, episodes_per_shard=episodes,
                  frames=json.loads((out / "merged/meta/info.json").read_text())["total_frames"],
                  input_mb=size / 1e6, runs=runs)
    print(f"merge {shards} shards x {episodes} pick episodes ({result['frames']} frames, "
          f"{size / 1e6:.1f} MB) x {repeats}: merge {result['merge_s']:.2f} s "
          f"({result['wall_s']:.1f} s with start-up), peak RSS {result['peak_rss_mb']:.0f} MB "
          f"(after imports {result['imported_rss_mb']:.0f} MB)", flush=True)
    return result


def _train_data(out: Path, pick_episodes: int, digits: int) -> dict[str, Path]:
    """The datasets of the training part (made once, then reused from ``OUT/train_data``)."""
    root = out / "train_data"
    made = {"digits": root / f"digits{digits}", "pick": root / f"pick{pick_episodes}"}
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if not (made["digits"] / "meta" / "info.json").is_file():
        subprocess.run([sys.executable, "-m", "ndp_il.cli", "synth-digits", "--num",
                        str(digits), "--seed", "0", "--out", str(made["digits"]),
                        "--overwrite"], check=True, env=env)
    if not (made["pick"] / "meta" / "info.json").is_file():
        subprocess.run([sys.executable, "-m", "ndp_il.cli", "collect", "--task", "pick",
                        "--episodes", str(pick_episodes), "--seed", "0", "--out",
                        str(made["pick"]), "--overwrite"], check=True, env=env)
    return made


def _train_once(dataset: Path, out: Path, processes: int, epochs: int,
                batch_size: int) -> tuple[float, int]:
    """One ``ndp-il train`` run: (median epoch time after the first, samples per epoch)."""
    args = ["train", "--model", "ndp", "--dataset", str(dataset), "--out", str(out),
            "--epochs", str(epochs), "--batch-size", str(batch_size), "--eval-every",
            str(epochs), "--seed", "0", "--overwrite"]
    launch = [sys.executable, "-m", "ndp_il.cli"] if processes == 1 else [
        str(Path(sys.executable).parent / "accelerate"), "launch", "--multi_gpu",
        f"--num_processes={processes}", "--num_machines=1", "--mixed_precision=no",
        "--dynamo_backend=no", "-m", "ndp_il.cli"]
    env = dict(os.environ, OMP_NUM_THREADS="1")  # one torch thread per process
    subprocess.run([*launch, *args], check=True, env=env, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    metrics = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    samples = int(json.loads((out / "config.json").read_text())["train_samples"])
    return statistics.median(m["epoch_time_s"] for m in metrics[1:]), samples


def bench_train(out: Path, repeats: int, epochs: int, pick_episodes: int,
                digits: int) -> dict:
    """Training samples/s of NDP with 1 vs 2 processes (accelerate launch), digits and Pick."""
    results = {}
    for name, dataset in _train_data(out, pick_episodes, digits).items():
        rates: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(repeats):
            for processes in (1, 2):
                epoch_s, samples = _train_once(dataset, out / "train" / f"{name}-{processes}",
                                               processes, epochs, batch_size=100)
                rates[processes].append(samples / epoch_s)
        one, two = statistics.median(rates[1]), statistics.median(rates[2])
        results[name] = {"samples_per_s": {"1": one, "2": two}, "ratio_2_over_1": two / one,
                         "runs": rates, "samples_per_epoch": samples, "epochs": epochs,
                         "batch_size": 100}
        print(f"train ndp on {name} ({samples} samples/epoch, batch 100, 1 torch thread "
              f"per process): 1 process {one:.0f} samples/s, 2 processes {two:.0f} "
              f"samples/s, ratio {two / one:.2f} (medians of {repeats})")
    return results


def main(argv: list[str] | None = None) -> int:
    """Run the selected parts and print their figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parts", default="collect,merge",
                        help=f"comma-separated: {', '.join(PARTS)} (default collect,merge)")
    parser.add_argument("--out", default="outputs/bench_scale",
                        help="working folder (the shards are kept there for the next run)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pick-episodes", type=int, default=100)
    parser.add_argument("--push-episodes", type=int, default=60)
    parser.add_argument("--shards", type=int, default=10)
    parser.add_argument("--shard-episodes", type=int, default=100)
    parser.add_argument("--digits", type=int, default=2000, help="digits of the train part")
    parser.add_argument("--train-epochs", type=int, default=4,
                        help="epochs per train run (the first is not timed)")
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    args = parser.parse_args(argv)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        parser.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                 "load_average": os.getloadavg()}}
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}", flush=True)
    if "collect" in parts:
        results["collect"] = bench_collect(out, {"pick": args.pick_episodes,
                                                 "push": args.push_episodes}, args.repeats)
    if "merge" in parts:
        results["merge"] = bench_merge(out, args.shards, args.shard_episodes, args.repeats)
    if "train" in parts:
        results["train"] = bench_train(out, args.repeats, args.train_epochs,
                                       args.pick_episodes, args.digits)
    results["machine"]["load_average_after"] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
