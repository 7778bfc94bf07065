"""The main job: digit writing end to end on a small default (synthesise, train, compare).

Notation as in :mod:`ndp_il.evaluation.digits`: errors are the paper's metric in px^2.
"""

from __future__ import annotations

from pathlib import Path

from ndp_il.core.atomic import FOLDER, atomic_output, check_output, replace_text
from ndp_il.data.digit_dataset import write_digit_dataset
from ndp_il.evaluation.digits import (
    comparison_table,
    evaluate_checkpoint,
    figure_traced_digits,
    per_class_table,
    write_json,
)
from ndp_il.models.registry import model_class
from ndp_il.training.loop import TrainConfig, train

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
    # built whole in a temporary folder and swapped in: a failed or interrupted demo leaves
    # an earlier one as it was (the checkpoints find their dataset by its relative path)
    with atomic_output(out, overwrite=overwrite, kind=FOLDER) as tmp:
        dataset = write_digit_dataset(tmp / "digits", num=num, seed=seed, progress=progress)
        config = TrainConfig(epochs=epochs, seed=seed, device=device,
                             eval_every=max(1, epochs // 3))
        checkpoints = {}
        for name in models:
            checkpoints[name] = tmp / "checkpoints" / name
            train(name, dataset, checkpoints[name], config, progress=progress)
        reports = [evaluate_checkpoint(path, dataset, trace_limit=trace_limit)
                   for path in checkpoints.values()]
        table = comparison_table(reports) + "\n\nPer-class test px^2:\n\n" + \
            per_class_table(reports)
        replace_text(tmp / "table.md", table + "\n")
        for report in reports:  # name the final paths, not the temporary ones
            report["checkpoint"] = str(out / Path(report["checkpoint"]).relative_to(tmp))
            report["dataset"] = str(out / "digits")
        write_json(tmp / "reports.json", {"reports": reports})
        figure_traced_digits(checkpoints, dataset, tmp / "traced_digits.png")
    return table
