"""Robot behaviour cloning grids: train and evaluate tasks x models x seeds, resumable.

Every run is ``ndp-il train`` on ``<demos>/<task>`` (resumed when a checkpoint stopped early)
followed by ``ndp-il eval`` (skipped when its report exists), so a grid that stops anywhere
continues where it stopped. ``--jobs`` runs go at a time, each with one torch thread and one
evaluation worker. Two studies:

- ``table1``: success on ``--episodes`` evaluation episodes from ``--eval-seed``
  (default 1000000), the figures of the README's robot table;
- ``choose-k``: NDP with every ``--k`` (``T`` = the episode length) on *validation* seeds
  (default from 500000, disjoint from both demonstrations and evaluation); the k with the
  highest validation success (ties: the smaller k) is the task's default.

Usage::

    python tools/run_robot_bc.py table1 --out runs/table1 [--tasks pick ...] [--seeds 0]
    python tools/run_robot_bc.py choose-k --out runs/choose_k [--k 1 5 10 25 T]

Writes ``results.json`` and ``summary.md`` (+ ``summary.png``) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

TASKS = ("throw", "pick", "push", "soccer", "faucet")
MODELS = ("mlp", "ndp", "cnn-dmp")
PAPER = {"throw": (0.528, 0.642), "pick": (0.672, 0.408), "push": (0.002, 0.208),
         "soccer": (0.885, 0.890), "faucet": (0.532, 0.790)}
EPISODE_LENGTH = {"throw": 50, "pick": 50, "push": 500, "soccer": 500, "faucet": 500}


def _cli(args: list[str], log: Path, threads: int) -> None:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    with open(log, "a") as handle:
        result = subprocess.run([sys.executable, "-m", "ndp_il.cli", *args], env=env,
                                stdout=handle, stderr=subprocess.STDOUT)
    if result.returncode != 0:
        raise RuntimeError(f"ndp-il {' '.join(args)} failed ({result.returncode}); see {log}")


def _epochs_done(folder: Path) -> int:
    config = folder / "config.json"
    return int(json.loads(config.read_text()).get("epoch", 0)) if config.is_file() else 0


def run_one(run: dict, args: argparse.Namespace) -> dict:
    """Train (or resume) and evaluate one run; return its evaluation report."""
    folder = Path(args.out) / run["task"] / run["name"]
    folder.parent.mkdir(parents=True, exist_ok=True)
    checkpoint, report = folder, folder.with_suffix(".eval.json")
    log = folder.with_suffix(".log")
    if report.is_file():
        return json.loads(report.read_text())
    done = _epochs_done(checkpoint)
    if done < args.epochs:
        command = ["train", "--model", run["model"], "--dataset",
                   str(Path(args.demos) / run["task"]), "--out", str(checkpoint), "--seed",
                   str(run["seed"]), "--epochs", str(args.epochs)]
        if done == 0:
            command += ["--overwrite", "--batch-size", str(args.batch_size)]
            if run["model_config"]:
                command += ["--model-config", json.dumps(run["model_config"])]
        else:
            command.append("--resume")
        _cli(command, log, args.threads)
    _cli(["eval", "--checkpoint", str(checkpoint), "--episodes", str(args.episodes),
          "--seed", str(args.eval_seed), "--workers", str(args.workers), "--out", str(report)],
         log, args.threads)
    return json.loads(report.read_text())


def plan(args: argparse.Namespace) -> list[dict]:
    """Every run of the grid."""
    runs = []
    for task in args.tasks:
        for seed in args.seeds:
            if args.study == "choose-k":
                for k in args.k:
                    value = EPISODE_LENGTH[task] if k == "T" else int(k)
                    runs.append({"task": task, "model": "ndp", "seed": seed, "k": value,
                                 "model_config": {"k": value},
                                 "name": f"ndp-k{value}-seed{seed}"})
            else:
                for model in args.models:
                    runs.append({"task": task, "model": model, "seed": seed,
                                 "model_config": {}, "name": f"{model}-seed{seed}"})
    return runs


def expert_rate(task: str) -> float | None:
    """The shipped expert's evaluated success rate (its card), if recorded."""
    card = Path(__file__).resolve().parents[1] / "ndp_il" / "experts" / "shipped" / task / \
        "card.json"
    if not card.is_file():
        return None
    evaluation = json.loads(card.read_text()).get("evaluation") or {}
    return float(evaluation["success_rate"]) if "success_rate" in evaluation else None


def chosen_k(results: list[dict]) -> dict[str, int]:
    """Per task the k with the highest validation success (ties: the smaller k)."""
    chosen = {}
    for task in dict.fromkeys(r["task"] for r in results):
        rates = {r["k"]: r["success_rate"] for r in results if r["task"] == task}
        best = max(rates.values())
        chosen[task] = min(k for k, v in rates.items() if v == best)
    return chosen


def summarise(results: list[dict], args: argparse.Namespace) -> str:
    """A markdown table of the grid (mean +- std over seeds)."""
    import numpy as np

    lines = []
    if args.study == "choose-k":
        ks = sorted({r["k"] for r in results})
        lines.append("| task | " + " | ".join(f"k={k}" for k in ks) + " | chosen |")
        lines.append("|---|" + "---:|" * (len(ks) + 1))
        chosen = chosen_k(results)
        for task, k in chosen.items():
            rates = {r["k"]: r["success_rate"] for r in results if r["task"] == task}
            cells = [f"{rates[k]:.2f}" if k in rates else "-" for k in ks]
            lines.append(f"| {task} | " + " | ".join(cells) + f" | {k} |")
        return "\n".join(lines)
    lines.append("| task | expert | " + " | ".join(args.models) +
                 " | paper NN | paper NDP |")
    lines.append("|---|---:|" + "---:|" * (len(args.models) + 2))
    for task in args.tasks:
        cells = []
        for model in args.models:
            rates = [r["success_rate"] for r in results
                     if r["task"] == task and r["model"] == model]
            if not rates:
                cells.append("-")
            elif len(rates) == 1:
                lo, hi = next(r["success_ci95"] for r in results
                              if r["task"] == task and r["model"] == model)
                cells.append(f"{rates[0]:.2f} [{lo:.2f}, {hi:.2f}]")
            else:
                cells.append(f"{np.mean(rates):.2f} +- {np.std(rates):.2f}")
        expert = expert_rate(task)
        lines.append(f"| {task} | {expert if expert is not None else '-'} | " +
                     " | ".join(cells) + f" | {PAPER[task][0]:.3f} | {PAPER[task][1]:.3f} |")
    return "\n".join(lines)


def plot(results: list[dict], args: argparse.Namespace, path: Path) -> None:
    """Grouped bars of the success rates (95 % Wilson intervals for single seeds)."""
    import numpy as np
    from matplotlib.figure import Figure

    groups = sorted({r["k"] for r in results}) if args.study == "choose-k" else args.models
    fig = Figure(figsize=(2 + 1.6 * len(args.tasks), 3.6))
    ax = fig.subplots()
    width = 0.8 / max(1, len(groups))
    for j, group in enumerate(groups):
        key = "k" if args.study == "choose-k" else "model"
        rows = [[r for r in results if r["task"] == t and r[key] == group] for t in args.tasks]
        means = [np.mean([r["success_rate"] for r in rs]) if rs else 0 for rs in rows]
        lows = [m - np.mean([r["success_ci95"][0] for r in rs]) if rs else 0
                for m, rs in zip(means, rows, strict=True)]
        highs = [np.mean([r["success_ci95"][1] for r in rs]) - m if rs else 0
                 for m, rs in zip(means, rows, strict=True)]
        ax.bar(np.arange(len(args.tasks)) + j * width, means, width, yerr=[lows, highs],
               capsize=2, label=f"k={group}" if args.study == "choose-k" else group)
    ax.set_xticks(np.arange(len(args.tasks)) + width * (len(groups) - 1) / 2, args.tasks)
    ax.set(ylabel="success rate", ylim=(0, 1.05),
           title="validation success by k" if args.study == "choose-k" else
           "behaviour cloning from 100 expert demonstrations")
    ax.legend(fontsize=7, ncol=len(groups))
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=("table1", "choose-k"))
    parser.add_argument("--out", required=True)
    parser.add_argument("--demos", default="datasets/demos", help="folder of <task> datasets")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=(*MODELS, "cnn"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--k", nargs="+", default=["1", "5", "10", "25", "T"])
    parser.add_argument("--epochs", type=int, default=71)
    parser.add_argument("--batch-size", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--eval-seed", type=int, default=None)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    if args.episodes is None:
        args.episodes = 30 if args.study == "choose-k" else 100
    if args.eval_seed is None:
        args.eval_seed = 500_000 if args.study == "choose-k" else 1_000_000
    Path(args.out).mkdir(parents=True, exist_ok=True)
    runs = plan(args)
    began = time.perf_counter()
    results = []
    with ThreadPoolExecutor(args.jobs) as pool:
        for run, report in zip(runs, pool.map(lambda r: run_one(r, args), runs), strict=True):
            row = {**run, "success_rate": report["success_rate"],
                   "success_ci95": report["success_ci95"], "mean_return": report["mean_return"],
                   "episodes": report["episodes"]}
            results.append(row)
            print(f"{run['task']} {run['name']}: success {row['success_rate']:.2f} "
                  f"[{row['success_ci95'][0]:.2f}, {row['success_ci95'][1]:.2f}] "
                  f"({time.perf_counter() - began:.0f} s)", flush=True)
    out = Path(args.out)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    if args.study == "choose-k":
        (out / "chosen_k.json").write_text(json.dumps(chosen_k(results), indent=2))
    table = summarise(results, args)
    (out / "summary.md").write_text(table + "\n")
    plot(results, args, out / "summary.png")
    print(table)
    print(f"total {time.perf_counter() - began:.0f} s")


if __name__ == "__main__":
    main()
