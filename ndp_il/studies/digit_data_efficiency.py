"""Digit data efficiency: test px^2 of every model at 100 ... 10,000 training digits, 3 seeds.

Each run trains on the first N digits of the dataset's training split (``ndp-il train
--train-limit N``) and is scored on the whole test split, the same for every size. Every size
gets the same number of gradient steps as the full run (``epochs = round(71 * n_train / N)``
for the ``n_train`` training digits, so 100 digits get 100x the epochs): with fixed epochs
the small sets would also be under-trained, which is not what data efficiency asks. Runs
resume (a finished one is skipped); ``data_efficiency.md`` / ``.json`` / ``.png`` are written
once every run is done.

``--tuning runs/tune_digits/tuning.json`` trains every model with the setting the fair tuning
protocol chose for it (:mod:`ndp_il.studies.digit_tuning`, ``tools/tune_digits.py``, chosen on
validation only), so the curves compare tuned models. A run on the whole training split is
then exactly one of that protocol's final runs; ``--reuse-full runs/tune_digits/final``
copies those (after checking that their model, seed, epochs and setting match) instead of
training them again.

Each run is a ``python -m ndp_il.cli train`` subprocess (``--jobs`` at a time);
``--in-process`` runs them one at a time in this process instead (no interpreter start-up per
run), for a small study or a test.

Notation: ``size`` (N) is the number of training digits of a run, ``n_train`` those of the
whole training split; a run's folder is ``<out>/n<size>/<model>-seed<s>``; px^2 is the
paper's metric (squared error of the 40x40-frame trajectory, averaged over points,
coordinates and digits), ``test_px2`` its value on the test split at the run's last epoch.
The runs go through :func:`ndp_il.studies.digit_tuning.run_ndp_il`.

    python tools/digit_data_efficiency.py --dataset datasets/digits --out runs/digit_efficiency \
        --tuning runs/tune_digits/tuning.json --reuse-full runs/tune_digits/final
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from ndp_il.core.atomic import FOLDER, atomic_output
from ndp_il.studies.digit_tuning import DEFAULT_SETTING, add_run_options, run_each, run_ndp_il
from ndp_il.studies.study_steps import save_png, write_text
from ndp_il.studies.table2 import finished_epochs

MODELS = ("ndp", "cnn", "cnn-dmp")
SIZES = (100, 300, 1000, 3000, 10000)


def epochs_for(size: int, n_train: int, base_epochs: int) -> int:
    """Epochs that give ``size`` digits the gradient steps of ``base_epochs`` on ``n_train``."""
    return max(1, round(base_epochs * n_train / size))


def load_settings(tuning: str | None, models: list[str]) -> dict[str, dict]:
    """Per model: lr, lr_schedule and model_config; the defaults, or the tuning's choice."""
    if tuning is None:
        return {m: {**DEFAULT_SETTING, "model_config": {}} for m in models}
    try:
        chosen = json.loads(Path(tuning).read_text())["chosen"]
    except (OSError, ValueError, KeyError) as error:
        raise SystemExit(f"--tuning {tuning}: not a tune_digits tuning.json ({error})") from None
    missing = [m for m in models if m not in chosen]
    if missing:
        raise SystemExit(f"--tuning {tuning} has no chosen setting for {missing}")
    return {m: {k: chosen[m][k] for k in DEFAULT_SETTING} for m in models}


def reusable(run: Path, model: str, seed: int, epochs: int, setting: dict,
             n_train: int) -> str | None:
    """Why ``run`` is not the full-size run asked for, or None when it is."""
    try:
        config = json.loads((run / "config.json").read_text())
    except (OSError, ValueError):
        return f"{run} has no readable config.json"
    train = config["train_config"]
    wanted = {"model": model, "seed": seed, "epoch": epochs, "lr": setting["lr"],
              "lr_schedule": setting["lr_schedule"], "validation_fraction": 0.0}
    found = {"model": config["model"], "seed": train["seed"], "epoch": config.get("epoch"),
             "lr": train["lr"], "lr_schedule": train.get("lr_schedule", "constant"),
             "validation_fraction": train.get("validation_fraction", 0.0)}
    wrong = [f"{k} {found[k]!r} (wanted {v!r})" for k, v in wanted.items() if found[k] != v]
    if train.get("train_limit", 0) not in (0, None, n_train):
        wrong.append(f"train_limit {train['train_limit']}")
    for key, value in setting["model_config"].items():
        if config["model_config"].get(key) != value:
            wrong.append(f"model_config.{key} {config['model_config'].get(key)!r}")
    return f"{run}: " + ", ".join(wrong) if wrong else None


def training_digits(dataset: str) -> int:
    """Digits in the dataset's training split, from ``info.json`` alone.

    Loading the dataset here would hold its arrays in this process for the whole study,
    beside those of every training run it starts.
    """
    from ndp_il.core.errors import NdpError
    from ndp_il.data.digit_dataset import read_splits
    from ndp_il.data.reader import read_layout

    try:
        splits = read_splits(read_layout(dataset))
        if "train" not in splits:
            raise NdpError(f"{dataset} has splits {sorted(splits)}, no 'train'")
        return len(splits["train"])
    except NdpError as error:
        raise SystemExit(f"error: {error}") from None


def run_one(model: str, size: int, seed: int, args: argparse.Namespace, n_train: int,
            setting: dict) -> Path:
    """Train (or resume, skip, or copy from ``--reuse-full``) one run of ``size`` digits."""
    out = Path(args.out) / f"n{size}" / f"{model}-seed{seed}"
    epochs = epochs_for(size, n_train, args.epochs)
    done = finished_epochs(out)
    if done >= epochs:
        return out
    if size == n_train and args.reuse_full:
        source = Path(args.reuse_full) / f"{model}-seed{seed}"
        problem = reusable(source, model, seed, epochs, setting, n_train)
        if problem:
            raise SystemExit(f"--reuse-full: {problem}")
        with atomic_output(out, overwrite=True, kind=FOLDER, inputs=[source]) as tmp:
            shutil.copytree(source, tmp)
        return out
    command = ["train", "--model", model, "--dataset", args.dataset, "--out", str(out),
               "--seed", str(seed), "--epochs", str(epochs), "--train-limit", str(size),
               "--eval-every", str(max(1, epochs // 5)), "--lr", repr(setting["lr"]),
               "--lr-schedule", setting["lr_schedule"]]
    if setting["model_config"]:
        command += ["--model-config", json.dumps(setting["model_config"])]
    command.append("--resume" if done else "--overwrite")
    out.parent.mkdir(parents=True, exist_ok=True)
    status = run_ndp_il(command, args.in_process, out.parent / f"{out.name}.log")
    if status != 0:
        raise SystemExit(f"ndp-il {' '.join(command)} failed (exit {status})")
    return out


def test_px2(folder: Path) -> float:
    """The run's last test px^2 (its ``metrics.jsonl``)."""
    lines = (folder / "metrics.jsonl").read_text().splitlines()
    return float([json.loads(x)["test_px2"] for x in lines if "test_px2" in json.loads(x)][-1])


def main(argv: list[str] | None = None) -> int:
    """The command line (``tools/digit_data_efficiency.py``): every run, the table, JSON and PNG."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="datasets/digits")
    parser.add_argument("--out", default="runs/digit_efficiency")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, default=71,
                        help="epochs of a run on the whole training split (71)")
    add_run_options(parser, "train")
    parser.add_argument("--tuning", default=None,
                        help="tune_digits tuning.json: train each model with its chosen setting")
    parser.add_argument("--reuse-full", default=None,
                        help="folder of finished whole-split runs (tune_digits final/) to copy")
    args = parser.parse_args(argv)
    settings = load_settings(args.tuning, args.models)

    n_train = training_digits(args.dataset)
    too_big = [s for s in args.sizes if s > n_train]
    if too_big:
        raise SystemExit(f"sizes {too_big} exceed the {n_train} training digits")
    # Seed by seed, so that a study stopped part-way already has whole curves for its first seeds.
    runs = [(m, n, s) for s in args.seeds for n in sorted(args.sizes) for m in args.models]
    run_each(run_one, [(*run, args, n_train, settings[run[0]]) for run in runs], args,
             "digit data efficiency")

    results = {m: {n: [test_px2(Path(args.out) / f"n{n}" / f"{m}-seed{s}") for s in args.seeds]
                   for n in args.sizes} for m in args.models}
    sizes = sorted(args.sizes)
    lines = ["| model | " + " | ".join(f"{n} digits" for n in sizes) + " |",
             "|---|" + "---:|" * len(sizes)]
    for model, by_size in results.items():
        lines.append(f"| {model} | " + " | ".join(
            f"{np.mean(by_size[n]):.2f} +- {np.std(by_size[n]):.2f}" for n in sizes) + " |")
    table = "\n".join(lines)
    out = Path(args.out)
    write_text(out / "data_efficiency.md", table + "\n")
    write_text(out / "data_efficiency.json",
               json.dumps({"test_px2": results, "settings": settings, "args": vars(args)},
                          indent=2))
    plot(results, sizes, out / "data_efficiency.png")
    print(table)
    return 0


def plot(results: dict, sizes: list[int], path: Path) -> None:
    """Test px^2 against training digits, per model (mean +- std over seeds), log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for model, by_size in results.items():
        ax.errorbar(sizes, [np.mean(by_size[n]) for n in sizes],
                    yerr=[np.std(by_size[n]) for n in sizes], marker="o", capsize=3,
                    label=model)
    ax.set(xscale="log", yscale="log", xlabel="training digits", ylabel="test px^2",
           title="digit data efficiency (equal gradient steps)")
    ax.legend()
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
