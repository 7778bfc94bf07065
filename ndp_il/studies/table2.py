"""Reproduce the paper's Table 2 / Figure 4 on our synthetic digits: 3 models x N seeds.

Trains ``ndp``, ``cnn`` and ``cnn-dmp`` with the same budget (default: the paper's 71 epochs,
batch 100) for each seed, ``--jobs`` runs at a time with one torch thread each, resuming any
unfinished run (so the whole study can span sessions), then runs ``ndp-il compare`` over all
checkpoints.

Protocol: a *run* is one model trained with one training seed on the dataset's whole training
split (``ndp-il train``, a ``python -m ndp_il.cli`` subprocess with ``--threads`` BLAS/OpenMP
threads, its output appended to ``<out>/<model>-seed<s>.log``); a run whose ``config.json``
already records ``--epochs`` finished epochs is skipped, one with fewer is resumed. Every
checkpoint is then scored on the test split by ``ndp-il compare`` (the paper's px^2: squared
error of the 40x40-frame trajectory, averaged over points, coordinates and digits; the first
``--trace-limit`` test digits traced by the MuJoCo robot) into ``<out>/compare``.

:func:`finished_epochs` (the epochs a checkpoint folder has done) is shared with the other
digit studies (:mod:`ndp_il.studies.digit_tuning`, :mod:`ndp_il.studies.digit_data_efficiency`).

Usage::

    python tools/run_table2.py --dataset datasets/digits --out checkpoints/table2 \
        [--seeds 0 1 2] [--epochs 71] [--jobs 2] [--device cpu]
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

from ndp_il.studies.study_steps import write_text

MODELS = ("ndp", "cnn", "cnn-dmp")


def finished_epochs(folder: Path) -> int:
    """Epochs the checkpoint in ``folder`` has finished (its ``config.json``); 0 when none."""
    config = folder / "config.json"
    if not config.is_file():
        return 0
    return int(json.loads(config.read_text()).get("epoch", 0))


def run_one(model: str, seed: int, args: argparse.Namespace) -> tuple[str, float]:
    """Train (or resume, or skip) one run; what happened and the seconds it took."""
    out = Path(args.out) / f"{model}-seed{seed}"
    done = finished_epochs(out)
    if done >= args.epochs:
        return f"{out}: already at epoch {done}", 0.0
    command = [sys.executable, "-m", "ndp_il.cli", "train", "--model", model, "--dataset",
               args.dataset, "--out", str(out), "--seed", str(seed), "--epochs",
               str(args.epochs), "--device", args.device, "--eval-every", str(args.eval_every)]
    command.append("--resume" if done > 0 else "--overwrite")
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))
    began = time.perf_counter()
    log = open(Path(args.out) / f"{model}-seed{seed}.log", "a")  # noqa: SIM115
    result = subprocess.run(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed with {result.returncode}")
    return f"{out}: trained to epoch {args.epochs}", time.perf_counter() - began


def main(argv: list[str] | None = None) -> int:
    """The command line (``tools/run_table2.py``): every run, then ``ndp-il compare``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="datasets/digits")
    parser.add_argument("--out", default="checkpoints/table2")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--models", nargs="+", default=list(MODELS))
    parser.add_argument("--epochs", type=int, default=71)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--trace-limit", type=int, default=2000)
    args = parser.parse_args(argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)

    runs = [(model, seed) for seed in args.seeds for model in args.models]
    began = time.perf_counter()
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        for message, seconds in pool.map(lambda run: run_one(*run, args), runs):
            print(f"{message} ({seconds / 60:.1f} min)", flush=True)
    print(f"all runs done in {(time.perf_counter() - began) / 60:.1f} min", flush=True)
    checkpoints = [str(Path(args.out) / f"{m}-seed{s}") for m, s in runs]
    subprocess.run([sys.executable, "-m", "ndp_il.cli", "compare", "--checkpoints", *checkpoints,
                    "--dataset", args.dataset, "--out", str(Path(args.out) / "compare"),
                    "--trace-limit", str(args.trace_limit), "--overwrite"], check=True)
    results = summarise_compare(Path(args.out) / "compare" / "reports.json")
    results["settings"] = {"dataset": args.dataset, "seeds": list(args.seeds),
                           "models": list(args.models), "epochs": args.epochs,
                           "trace_limit": args.trace_limit, "device": args.device}
    write_text(Path(args.out) / "results.json", json.dumps(results, indent=2) + "\n")
    print(f"wrote {Path(args.out) / 'results.json'}")
    return 0


def training_commits(checkpoint: str | Path) -> list[str]:
    """The commits that trained a checkpoint (its ``config.json``'s ``trained_by``), in order."""
    try:
        config = json.loads((Path(checkpoint) / "config.json").read_text())
    except (OSError, ValueError):
        return []
    return list(dict.fromkeys(t["commit"] for t in config.get("trained_by") or []
                              if t.get("commit")))


def summarise_compare(reports_file: Path) -> dict:
    """Table 2's ``results.json`` from ``ndp-il compare``'s ``reports.json``.

    Per model: the train and test px^2 of every seed and their mean and (population) std,
    the paper's figures, the commits that trained each checkpoint (``trained_at``; empty for
    a checkpoint written before checkpoints recorded them), and the provenance (commit,
    command, machine) of this summary.
    """
    import numpy as np

    from ndp_il.core.provenance import provenance
    from ndp_il.evaluation.digits import PAPER_TABLE2

    reports = json.loads(Path(reports_file).read_text())["reports"]
    summary: dict[str, dict] = {}
    for report in reports:
        cell = summary.setdefault(report["model"], {"test_px2": [], "train_px2": [],
                                                     "checkpoints": [], "trained_at": []})
        cell["test_px2"].append(float(report["test"]["px2"]))
        cell["train_px2"].append(float(report["train"]["px2"]) if "train" in report else None)
        cell["checkpoints"].append(report["checkpoint"])
        cell["trained_at"].append(training_commits(report["checkpoint"]))
    for model, cell in summary.items():
        test = np.asarray(cell["test_px2"])
        cell.update(mean=float(test.mean()), std=float(test.std()), n=int(test.size),
                    paper_test_px2=PAPER_TABLE2.get(model, (None, None))[1])
    return {"summary": summary, "provenance": provenance()}
