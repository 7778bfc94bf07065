"""Training throughput of ``ndp-il rl train``: environment steps per second, per task and algo.

Each measurement is :func:`ndp_il.rl.training.train_rl` from scratch for ``--updates`` PPO
updates of the paper's batch (2,048 control steps each) with validation off, timed from the
call to its return: the steps PPO collects (the env, the policy's forward pass, the DMP for
NDP) and its 10 epochs of 32 minibatches per update, i.e. what a real run pays per step. The
figure is the median over ``--repeats`` of ``steps / seconds``; the hours for one run of
``--budget`` steps and for the whole comparison (tasks x 3 algos x ``--seeds``) follow from it.
One torch thread (the comparison runs one process per core).

    python tools/bench_rl_steps.py                          # all tasks and algos, 2 updates
    python tools/bench_rl_steps.py --tasks throw pick --algos ppo ndp --repeats 3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import TASKS, task_spec
from ndp_il.rl.settings import ALGOS, PPO_HYPERPARAMETERS


def steps_per_second(task: str, algo: str, updates: int, seed: int) -> float:
    """Control steps per second of one fresh ``rl train`` run of ``updates`` updates."""
    from ndp_il.rl.training import train_rl

    steps = updates * PPO_HYPERPARAMETERS["batch"]
    with tempfile.TemporaryDirectory() as tmp:
        began = time.perf_counter()
        result = train_rl(task, algo, steps, seed, Path(tmp) / "run", progress=False,
                          eval_every=0)
        seconds = time.perf_counter() - began
    return int(result["steps"]) / seconds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--updates", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=int, default=1_000_000,
                        help="steps of one run, for the hours column")
    parser.add_argument("--seeds", type=int, default=3, help="training seeds per cell")
    parser.add_argument("--json", default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    try:
        for task in args.tasks:
            task_spec(task)
        if args.updates < 1 or args.repeats < 1 or args.budget < 1 or args.seeds < 1:
            raise NdpError("--updates, --repeats, --budget and --seeds must be at least 1")
    except NdpError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    rows = []
    print(f"| task | algo | steps/s (median of {args.repeats}) | h per {args.budget:,} steps |")
    print("|---|---|---:|---:|")
    for task in args.tasks:
        for algo in args.algos:
            rates = [steps_per_second(task, algo, args.updates, args.seed + r)
                     for r in range(args.repeats)]
            rate = statistics.median(rates)
            hours = args.budget / rate / 3600
            rows.append({"task": task, "algo": algo, "steps_per_s": rate, "runs": rates,
                         "hours_per_run": hours})
            print(f"| {task} | {algo} | {rate:.0f} | {hours:.2f} |", flush=True)
    total = sum(r["hours_per_run"] for r in rows) * args.seeds
    print(f"the comparison ({len(args.tasks)} tasks x {len(args.algos)} algos x {args.seeds} "
          f"seeds x {args.budget:,} steps): {total:.1f} h on one core, "
          f"{total / 2:.1f} h with 2 jobs")
    if args.json:
        from ndp_il.core.provenance import provenance
        from ndp_il.studies.study_steps import write_text

        write_text(Path(args.json), json.dumps({"rows": rows, "updates": args.updates,
                                                "budget": args.budget, "seeds": args.seeds,
                                                "one_core_hours": total,
                                                "provenance": provenance()}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
