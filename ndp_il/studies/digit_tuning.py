"""A fair tuning protocol for the digit models: the same budget each, chosen on validation.

1. **Trials.** Per model, ``--trials`` settings: trial 0 is the model's defaults (the untuned
   Table 2), the others are drawn at random (seeded by ``--seed`` and the model's name) from
   the knobs that matter to it:

   - every model: the Adam step size (log-uniform in [1e-4, 3e-3]) and its schedule
     (constant or cosine);
   - NDP: the output scale of ``w`` (``w_scale`` in {300, 1000, 3000}) and the number of
     basis functions N (``n_basis`` in {10, 20, 30});
   - CNN-DMP: the ridge of its fitted targets (``fit_ridge`` log-uniform in [1e-4, 1e-1]).

   Each trial trains with ``--validation-fraction``: the last share of the *training* split is
   held out as validation and the test split is never loaded.
2. **Choice.** The trial with the lowest validation px^2 at its last epoch, per model.
3. **Final runs.** The chosen setting retrained on the whole training split with each of
   ``--seeds``, then ``ndp-il compare`` on the test split: the tuned Table 2.

Every run resumes (a finished one is skipped), so the study can span sessions. Each run is a
``python -m ndp_il.cli`` subprocess (``--jobs`` at a time); ``--in-process`` runs them one at a
time in this process instead, which spares each run the start-up of a new interpreter
(importing torch and the dataset libraries: tens of seconds on a slow machine), worth it for a
small study or a test. Outputs in
``--out``: ``trials/<model>/trial<i>``, ``final/<model>-seed<s>``, ``compare/`` and
``compare_robot_limits/`` (the same final checkpoints traced by the servo-limited robot),
``tuning.md`` / ``tuning.json`` (every trial's setting and validation px^2, the choices).

Notation: a *setting* is ``{"lr", "lr_schedule", "model_config"}`` (:data:`DEFAULT_SETTING`
is the untuned one); px^2 is the paper's metric (squared error of the 40x40-frame
trajectory, averaged over points, coordinates and digits), ``valid_px2`` on the validation
share, ``test_px2`` on the test split. :func:`run_ndp_il` (one ``ndp-il`` command, as a
subprocess or in this process) is shared with :mod:`ndp_il.studies.digit_data_efficiency`.

    python tools/tune_digits.py --dataset datasets/digits --out runs/tune_digits
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import runpy
import subprocess
import sys
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ndp_il.core.progress import progress_bar
from ndp_il.studies.study_steps import write_text
from ndp_il.studies.table2 import finished_epochs

MODELS = ("ndp", "cnn", "cnn-dmp")
DEFAULT_LR = 1e-3
DEFAULT_SETTING = {"lr": DEFAULT_LR, "lr_schedule": "constant", "model_config": {}}


def draw_settings(model: str, trials: int, seed: int) -> list[dict]:
    """``trials`` settings of ``model``: its defaults first, then seeded random draws."""
    rng = np.random.default_rng([seed, zlib.crc32(model.encode())])
    settings = [{**DEFAULT_SETTING, "model_config": {}}]
    for _ in range(trials - 1):
        setting = {"lr": float(10 ** rng.uniform(-4, np.log10(3e-3))),
                   "lr_schedule": str(rng.choice(["constant", "cosine"])), "model_config": {}}
        if model == "ndp":
            setting["model_config"] = {"w_scale": float(rng.choice([300.0, 1000.0, 3000.0])),
                                       "n_basis": int(rng.choice([10, 20, 30]))}
        elif model == "cnn-dmp":
            setting["model_config"] = {"fit_ridge": float(10 ** rng.uniform(-4, -1))}
        settings.append(setting)
    return settings[:trials]


def last_metric(folder: Path, key: str) -> float | None:
    """The last value of ``key`` in the run's ``metrics.jsonl``; None when it never appears."""
    lines = (folder / "metrics.jsonl").read_text().splitlines()
    values = [json.loads(line).get(key) for line in lines]
    values = [v for v in values if v is not None]
    return float(values[-1]) if values else None


def run_ndp_il(arguments: list[str], in_process: bool, log: Path | None = None) -> int:
    """``ndp-il ARGUMENTS``; its exit status.

    Its stdout and stderr are appended to ``log``, or (``log`` None) its stdout is dropped and
    its stderr left alone. A subprocess with one BLAS/OpenMP thread (so that ``--jobs`` runs
    share the cores), or, with ``in_process``, the ``ndp-il`` entry point called here (the caller
    runs those one at a time, in the main thread).
    """
    with contextlib.ExitStack() as stack:
        stream = (stack.enter_context(open(log, "a")) if log is not None
                  else stack.enter_context(open(os.devnull, "w")))
        if not in_process:
            env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
            stderr = subprocess.STDOUT if log is not None else None
            return subprocess.run([sys.executable, "-m", "ndp_il.cli", *arguments], env=env,
                                  stdout=stream, stderr=stderr).returncode
        # The in-process twin of ``python -m ndp_il.cli``: the command line's program run by its
        # module name, as the subprocess above runs it, not imported (studies sit below cli).
        ndp_il_main = runpy.run_module("ndp_il.cli", run_name="ndp_il_in_process")["main"]
        stack.enter_context(contextlib.redirect_stdout(stream))
        if log is not None:
            stack.enter_context(contextlib.redirect_stderr(stream))
        return ndp_il_main(arguments)


def train_run(model: str, setting: dict, out: Path, seed: int, validation: bool,
              args: argparse.Namespace) -> Path:
    """Train (or resume, or skip) one run; its log goes next to it."""
    if finished_epochs(out) >= args.epochs:
        return out
    command = ["train", "--model", model, "--dataset", args.dataset, "--out", str(out),
               "--seed", str(seed), "--epochs", str(args.epochs), "--eval-every",
               str(args.eval_every), "--lr", repr(setting["lr"]), "--lr-schedule",
               setting["lr_schedule"]]
    if validation:
        command += ["--validation-fraction", str(args.validation_fraction)]
    if setting["model_config"]:
        command += ["--model-config", json.dumps(setting["model_config"])]
    command.append("--resume" if finished_epochs(out) > 0 else "--overwrite")
    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.parent / f"{out.name}.log"
    status = run_ndp_il(command, args.in_process, log)
    if status != 0:
        raise SystemExit(f"ndp-il {' '.join(command)} failed (exit {status}); see {log}")
    return out


def add_run_options(parser: argparse.ArgumentParser, commands: str) -> None:
    """``--jobs`` and ``--in-process``: how a study runs its ``ndp-il COMMANDS``."""
    parser.add_argument("--jobs", type=int, default=2,
                        help="runs at a time, a subprocess each (2)")
    parser.add_argument("--in-process", action="store_true",
                        help=f"run every ndp-il {commands} in this process, one at a time, "
                             "instead of a subprocess each: no interpreter start-up per run "
                             "(for small studies and tests; --jobs is then unused)")


def run_each(function, jobs: list[tuple], args: argparse.Namespace, desc: str) -> list:
    """``function(*job)`` for each job; the results in job order.

    ``--jobs`` at a time in threads (each runs its subprocess), or one at a time in the main
    thread with ``--in-process`` (ndp-il sets signal handlers).
    """
    if args.in_process:
        return [function(*job) for job in progress_bar(jobs, desc=desc, unit="run")]
    with ThreadPoolExecutor(max_workers=args.jobs) as pool, \
            progress_bar(total=len(jobs), desc=desc, unit="run") as bar:
        futures = [pool.submit(function, *job) for job in jobs]
        results = []
        for future in futures:
            results.append(future.result())
            bar.update(1)
    return results


def run_all(jobs: list, args: argparse.Namespace, desc: str) -> list[Path]:
    """:func:`train_run` each job (:func:`run_each`)."""
    return run_each(train_run, [(*job, args) for job in jobs], args, desc)


def describe(setting: dict) -> str:
    """A setting in one short line (``lr 0.001, constant, w_scale 1000``)."""
    parts = [f"lr {setting['lr']:.2g}", setting["lr_schedule"]]
    parts += [f"{k} {v:g}" for k, v in setting["model_config"].items()]
    return ", ".join(parts)


def main(argv: list[str] | None = None) -> int:
    """The command line (``tools/tune_digits.py``): trials, choice, final runs, report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="datasets/digits")
    parser.add_argument("--out", default="runs/tune_digits")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    parser.add_argument("--trials", type=int, default=6, help="settings per model (6)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random draws (0)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="training seeds of the final runs (0 1 2)")
    parser.add_argument("--epochs", type=int, default=71)
    parser.add_argument("--eval-every", type=int, default=10)
    parser.add_argument("--validation-fraction", type=float, default=0.1)
    add_run_options(parser, "train / compare")
    parser.add_argument("--trace-limit", type=int, default=500)
    args = parser.parse_args(argv)
    if args.trials < 1:
        raise SystemExit("--trials must be at least 1")
    out = Path(args.out)

    settings = {m: draw_settings(m, args.trials, args.seed) for m in args.models}
    trial_jobs = [(m, s, out / "trials" / m / f"trial{i}", 0, True)
                  for i in range(args.trials) for m in args.models
                  for s in [settings[m][i]]]
    run_all(trial_jobs, args, "tuning trials")
    trials, chosen = {}, {}
    for model in args.models:
        scores = [last_metric(out / "trials" / model / f"trial{i}", "valid_px2")
                  for i in range(args.trials)]
        trials[model] = [{**settings[model][i], "valid_px2": scores[i]}
                         for i in range(args.trials)]
        best = int(np.argmin([np.inf if s is None else s for s in scores]))
        chosen[model] = {"trial": best, **settings[model][best]}

    final_jobs = [(m, chosen[m], out / "final" / f"{m}-seed{s}", s, False)
                  for s in args.seeds for m in args.models]
    checkpoints = run_all(final_jobs, args, "final runs")
    for folder, extra in (("compare", []), ("compare_robot_limits", ["--robot-limits"])):
        command = ["compare", "--checkpoints", *map(str, checkpoints), "--dataset",
                   args.dataset, "--out", str(out / folder), "--trace-limit",
                   str(args.trace_limit), "--overwrite", *extra]
        status = run_ndp_il(command, args.in_process)
        if status != 0:
            raise SystemExit(f"ndp-il {' '.join(command)} failed (exit {status})")

    lines = ["| model | trial | setting | validation px^2 | chosen |", "|---|---:|---|---:|---|"]
    for model in args.models:
        for i, trial in enumerate(trials[model]):
            score = "-" if trial["valid_px2"] is None else f"{trial['valid_px2']:.3f}"
            lines.append(f"| {model} | {i} | {describe(trial)} | {score} | "
                         f"{'**yes**' if i == chosen[model]['trial'] else ''} |")
    table = (out / "compare" / "table.md").read_text()
    limited = (out / "compare_robot_limits" / "table.md").read_text().split("\n\n")[0]
    text = ("Tuning trials (validation = the last "
            f"{args.validation_fraction:g} of the training split; trial 0 = the defaults):\n\n"
            + "\n".join(lines) + "\n\nTuned Table 2 (the chosen settings, seeds "
            + " ".join(map(str, args.seeds)) + ", test split):\n\n" + table
            + "\n\nThe same checkpoints traced by the robot with limits "
            f"(--robot-limits, first {args.trace_limit} test digits):\n\n" + limited + "\n")
    write_text(out / "tuning.md", text)
    write_text(out / "tuning.json", json.dumps(
        {"trials": trials, "chosen": chosen, "args": vars(args)}, indent=2))
    print(text)
    return 0
