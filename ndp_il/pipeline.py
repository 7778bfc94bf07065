"""The main job: digit writing end to end on a small default (synthesise, train, compare).

Notation as in :mod:`ndp_il.evaluate`: errors are the paper's metric in px^2.
"""

from __future__ import annotations

from pathlib import Path

from ndp_il.atomic import FOLDER, check_output, replace_text
from ndp_il.data.digit_dataset import write_digit_dataset
from ndp_il.evaluate import (
    comparison_table,
    evaluate_checkpoint,
    figure_traced_digits,
    per_class_table,
    write_json,
)
from ndp_il.models.registry import model_class
from ndp_il.train import TrainConfig, train

DIGIT_MODELS = ("ndp", "cnn", "cnn-dmp")


def run_digit_pipeline(out: str | Path = "outputs/demo", *, num: int = 2000, epochs: int = 15,
                       seed: int = 0, models: tuple[str, ...] = DIGIT_MODELS,
                       device: str = "cpu", trace_limit: int = 500,
                       overwrite: bool = False, progress: bool = True) -> str:
    """Synthesise ``num`` digits, train every model for ``epochs``, evaluate and compare.

    Writes ``out/digits`` (dataset), ``out/checkpoints/<model>``, ``out/table.md``,
    ``out/reports.json`` and ``out/traced_digits.png``; returns the table.
    """
    out = check_output(out, overwrite=overwrite, kind=FOLDER)
    for name in models:
        model_class(name)
    dataset = write_digit_dataset(out / "digits", num=num, seed=seed, overwrite=True,
                                  progress=progress)
    config = TrainConfig(epochs=epochs, seed=seed, device=device,
                         eval_every=max(1, epochs // 3))
    checkpoints = {}
    for name in models:
        checkpoints[name] = out / "checkpoints" / name
        train(name, dataset, checkpoints[name], config, overwrite=True, progress=progress)
    reports = [evaluate_checkpoint(path, dataset, trace_limit=trace_limit)
               for path in checkpoints.values()]
    table = comparison_table(reports) + "\n\nPer-class test px^2:\n\n" + per_class_table(reports)
    replace_text(out / "table.md", table + "\n")
    write_json(out / "reports.json", {"reports": reports}, overwrite=True)
    figure_traced_digits(checkpoints, dataset, out / "traced_digits.png", overwrite=True)
    return table
