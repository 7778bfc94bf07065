"""Benchmark robot evaluation: episodes per minute by worker count, and policy cost per step.

Two measurements on one task (medians over ``--repeats``):

- ``ndp-il eval`` throughput (:func:`ndp_il.evaluation.robots.evaluate_robot_checkpoint`) with
  1 and with ``--workers`` processes on the same seeded episodes, and their ratio (target: 2
  workers >= 1.6x of 1 on a 2-core machine); the per-episode results must be identical;
- the policy's own cost per environment step (``select_action`` on recorded observations, one
  torch thread, no simulation) of NDP against the MLP: NDP runs one forward pass and one DMP
  integration per ``k`` steps, the MLP one forward pass per step; printed as NDP / MLP.

The checkpoints are trained here for one epoch on a small collection (speed does not depend on
how well they were trained) unless ``--checkpoints`` gives ``mlp=DIR ndp=DIR``.

Usage::

    python tools/bench_eval.py [--task pick] [--episodes 40] [--workers 2] [--repeats 3]
        [--checkpoints mlp=DIR ndp=DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from ndp_il.data.robot_dataset import load_robot_dataset
from ndp_il.evaluation.robots import evaluate_robot_checkpoint
from ndp_il.training.checkpoint import load_model


def make_checkpoints(task: str, folder: Path) -> dict[str, Path]:
    """A 6-episode expert collection and a one-epoch ``mlp`` and ``ndp`` on it."""
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert
    from ndp_il.training.loop import TrainConfig, train

    demos = folder / "demos"
    collect(task, demos, 6, load_expert(task).act, seed=0, progress=False)
    paths = {}
    for model in ("mlp", "ndp"):
        paths[model] = folder / model
        train(model, demos, paths[model], TrainConfig(epochs=1), progress=False)
    return paths


def policy_step_cost(checkpoint: Path, states: torch.Tensor, repeats: int) -> float:
    """Median seconds of ``select_action`` per step over recorded observations."""
    policy, _, _ = load_model(checkpoint)
    times = []
    for _ in range(repeats):
        policy.reset()
        began = time.perf_counter()
        for s in states:
            policy.select_action({"observation.state": s[None]})
        times.append((time.perf_counter() - began) / len(states))
    return statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--checkpoints", nargs="*", default=None, help="mlp=DIR ndp=DIR")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        if args.checkpoints:
            paths = {k: Path(v) for k, v in (item.split("=", 1) for item in args.checkpoints)}
        else:
            paths = make_checkpoints(args.task, Path(tmp))
        rates: dict[int, list[float]] = {1: [], args.workers: []}
        per_episode = {}
        for _ in range(args.repeats):
            for workers in rates:
                report = evaluate_robot_checkpoint(paths["ndp"], episodes=args.episodes,
                                                   seed=1_000_000, workers=workers,
                                                   progress=False)
                rates[workers].append(report["episodes_per_minute"])
                per_episode.setdefault(workers, report["per_episode"])
        same = per_episode[1] == per_episode[args.workers]
        config = json.loads((paths["ndp"] / "config.json").read_text())
        demos = load_robot_dataset(config["dataset"])
        states = torch.from_numpy(demos.states[0].copy())
        cost = {m: policy_step_cost(paths[m], states, args.repeats) for m in ("mlp", "ndp")}
    one, many = statistics.median(rates[1]), statistics.median(rates[args.workers])
    result = {"task": args.task, "episodes": args.episodes,
              "episodes_per_minute_1": one, f"episodes_per_minute_{args.workers}": many,
              "worker_speedup": many / one, "same_per_episode_results": same,
              "mlp_step_ms": 1e3 * cost["mlp"], "ndp_step_ms": 1e3 * cost["ndp"],
              "ndp_over_mlp": cost["ndp"] / cost["mlp"], "ndp_k": config["model_config"]["k"]}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"{args.task}: {one:.0f} episodes/min with 1 worker, {many:.0f} with {args.workers} "
          f"({many / one:.2f}x); identical per-episode results: {same}")
    print(f"policy cost per step: mlp {1e3 * cost['mlp']:.3f} ms, ndp {1e3 * cost['ndp']:.3f} "
          f"ms (ndp / mlp = {cost['ndp'] / cost['mlp']:.2f})")


if __name__ == "__main__":
    main()
