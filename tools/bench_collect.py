"""Benchmark demonstration collection against the bare environment step rate.

For a task and policy, measures (medians over ``--repeats``) the steps per second of

- ``bare``: the same episodes (same seeds, same policy) stepped in a plain loop, nothing kept;
- ``collect``: :func:`ndp_il.collection.collect.collect` writing them to a LeRobot dataset with its
  defaults (the writer in a worker process, :mod:`ndp_il.data.writer_process`, flushed every
  10 episodes), so interrupt-safe;
- ``collect_inline``: the same with the writer in the collecting process
  (``background_writer=False``), for comparison;

and prints the rates and the ratios to bare. Target (issue 4): collect >= 80 % of bare,
without video. The collect rates count the loop from the first episode to the final flush
(dataset creation, a one-off ~50 ms, excluded).

Usage::

    python tools/bench_collect.py [--task pick] [--episodes 20] [--policy expert|scripted]
        [--repeats 3] [--json]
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

import ndp_il.collection.collect as collect_module
from ndp_il.envs.registry import make_env, task_spec
from ndp_il.envs.rollout import run_episode


def make_policy(kind: str, task: str, env_box: list):
    if kind == "expert":
        from ndp_il.experts import load_expert

        return load_expert(task).act
    if kind == "scripted":
        from ndp_il.envs import jaco_scripted as jaco

        script = {"pick": jaco.scripted_pick_action, "throw": jaco.scripted_throw_action}[task]
        return lambda obs: script(env_box[0])
    return lambda obs: np.zeros(task_spec(task).act_dim, np.float32)


def bare_rate(task: str, policy, episodes: int, seed: int, env_box: list) -> float:
    env = make_env(task, seed=seed)
    env_box[0] = env
    spec = task_spec(task)
    stop = spec.stop_after_success
    start, steps = time.perf_counter(), 0
    for i in range(episodes):
        episode = run_episode(env, policy, seed + i, max_steps=spec.max_steps,
                              stop_after_success=stop,
                              success_at_any_step=spec.success_at_any_step)
        steps += len(episode.actions)
    env.close()
    return steps / (time.perf_counter() - start)


def collect_rate(task: str, policy, episodes: int, seed: int, env_box: list,
                 background: bool = True) -> float:
    folder = Path(tempfile.mkdtemp(prefix="bench-collect-"))
    real_make_env = collect_module.make_env

    def make_and_bind(*args, **kwargs):
        env_box[0] = real_make_env(*args, **kwargs)
        return env_box[0]

    collect_module.make_env = make_and_bind
    try:
        summary = collect_module.collect(task, folder / "ds", episodes, policy, seed=seed,
                                         progress=False, background_writer=background)
    finally:
        collect_module.make_env = real_make_env
        shutil.rmtree(folder, ignore_errors=True)
    return summary["steps_per_s"]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="pick")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--policy", default="expert", choices=["expert", "scripted", "zero"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    env_box: list = [None]
    policy = make_policy(args.policy, args.task, env_box)
    bare, coll, inline = [], [], []
    for _ in range(args.repeats):  # interleaved, so machine noise hits all alike
        bare.append(bare_rate(args.task, policy, args.episodes, args.seed, env_box))
        coll.append(collect_rate(args.task, policy, args.episodes, args.seed, env_box))
        inline.append(collect_rate(args.task, policy, args.episodes, args.seed, env_box,
                                   background=False))
    result = {"task": args.task, "policy": args.policy, "episodes": args.episodes,
              "bare_steps_per_s": statistics.median(bare),
              "collect_steps_per_s": statistics.median(coll),
              "collect_inline_steps_per_s": statistics.median(inline)}
    result["collect_over_bare"] = result["collect_steps_per_s"] / result["bare_steps_per_s"]
    result["collect_inline_over_bare"] = (result["collect_inline_steps_per_s"]
                                          / result["bare_steps_per_s"])
    result["median_paired_ratio"] = statistics.median(c / b for c, b in zip(coll, bare,
                                                                           strict=True))
    result["target_met"] = result["collect_over_bare"] >= 0.8
    print(f"{args.task} with the {args.policy} policy, {args.episodes} episodes, median of "
          f"{args.repeats}: bare {result['bare_steps_per_s']:.0f} steps/s, collect "
          f"{result['collect_steps_per_s']:.0f} steps/s, ratio {result['collect_over_bare']:.2f}"
          f" (target >= 0.80: {'MET' if result['target_met'] else 'MISSED'}; median of the "
          f"paired ratios {result['median_paired_ratio']:.2f}); in-process "
          f"writer {result['collect_inline_steps_per_s']:.0f} steps/s, ratio "
          f"{result['collect_inline_over_bare']:.2f}")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
