"""Evaluation of digit-writing checkpoints: the paper's metric, MuJoCo tracing, tables, figures.

Notation: trajectories ``y (E, T + 1, 2)`` in px of the 40x40 frame; ``y0`` the first point.
The metric (paper Table 2): per sample, the squared error averaged over the ``T + 1`` points
and 2 coordinates, in px^2, then averaged over samples; reported overall and per digit class,
on the train and test splits. The MuJoCo rollout has the planar pen robot of
:mod:`ndp_il.envs.tracer` trace each predicted trajectory; we report the traced path's error
against the demonstration (same metric) and the tracking lag; with ``robot_limits`` the
robot has realistic servo torque limits and the report gives the share of physics steps in
which a servo saturated ("saturated %" in the table). Smoothness: the RMS jerk of the
predictions and of the demonstrations (:mod:`ndp_il.evaluation.smoothness`, px / s^3 at
the dataset's fps).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ndp_il.core.atomic import FILE, atomic_output
from ndp_il.core.inputs import trained_dataset
from ndp_il.data.digit_dataset import DIGIT_FPS, DigitArrays, load_digit_dataset
from ndp_il.data.reader import read_layout
from ndp_il.envs.tracer import (
    ROBOT_LIMITS_NM,
    TORQUE_LIMITS_NM,
    PenTracer,
    TracerConfig,
    traced_error_px2,
)
from ndp_il.evaluation.smoothness import rms_jerk
from ndp_il.training.checkpoint import load_model
from ndp_il.training.digit_data import per_sample_px2, predict_px, to_tensors

MODEL_ORDER = ("ndp", "cnn", "cnn-dmp")
PAPER_TABLE2 = {"cnn": (10.42, 10.59), "cnn-dmp": (9.44, 8.46), "ndp": (0.70, 0.74)}


@dataclass
class SplitResult:
    """Predictions and errors of one model on one split."""

    predicted_px: np.ndarray  # (E, T + 1, 2)
    error_px2: np.ndarray  # (E,) per-sample metric
    labels: np.ndarray
    jerk_rms: float | None = None  # RMS jerk of the predictions, px / s^3
    demo_jerk_rms: float | None = None  # ... and of the demonstrations

    def summary(self) -> dict:
        """Overall and per-class mean of the metric, and the RMS jerks."""
        per_class = {str(c): float(self.error_px2[self.labels == c].mean())
                     for c in np.unique(self.labels)}
        summary = {"px2": float(self.error_px2.mean()), "px2_std": float(self.error_px2.std()),
                   "per_class_px2": per_class, "samples": len(self.labels)}
        if self.jerk_rms is not None:
            summary.update(jerk_rms_px_s3=self.jerk_rms, demo_jerk_rms_px_s3=self.demo_jerk_rms)
        return summary


def predict_split(model, normalizer, arrays: DigitArrays, device="cpu",
                  fps: float = DIGIT_FPS) -> SplitResult:
    """Run a model on a split and score it against the demonstrations.

    ``fps`` is the dataset's (its trajectories' points per second), for the jerk.
    """
    data = to_tensors(arrays, normalizer).to(device)
    predicted = predict_px(model, data, normalizer)
    target = torch.from_numpy(arrays.trajectory)
    return SplitResult(predicted.numpy(), per_sample_px2(predicted, target).numpy(),
                       arrays.label, rms_jerk(predicted.numpy(), fps),
                       rms_jerk(arrays.trajectory, fps))


def trace_predictions(predicted_px: np.ndarray, demonstrations_px: np.ndarray,
                      progress: bool = False, robot_limits: bool = False) -> dict:
    """Trace predicted trajectories with the MuJoCo pen robot; errors vs the demonstrations.

    ``robot_limits``: the servos have the realistic torque limits :data:`ROBOT_LIMITS_NM`
    instead of the generous default; the report then says how often they saturate.
    """
    limits = ROBOT_LIMITS_NM if robot_limits else TORQUE_LIMITS_NM
    tracer = PenTracer(TracerConfig(torque_limits_nm=limits))
    results = tracer.trace_batch(predicted_px, progress=progress)
    traced = np.stack([r.traced_px for r in results])
    traced_vs_demo = traced_error_px2(traced, demonstrations_px)
    return {
        "traced_px": traced,
        "traced_vs_demo_px2": float(np.mean(traced_vs_demo)),
        "traced_vs_prediction_px2": float(np.mean([r.error_px2 for r in results])),
        "lag_ms": float(1e3 * np.mean([r.lag_s for r in results])),
        "clipped_points": int(sum(r.clipped for r in results)),
        "traced": len(results),
        "robot_limits": robot_limits,
        "torque_limits_nm": list(limits),
        "saturated_step_fraction": float(np.mean([r.saturated_fraction for r in results])),
        "saturated_trace_fraction": float(np.mean([r.saturated_fraction > 0
                                                   for r in results])),
    }


def evaluate_checkpoint(checkpoint: str | Path, dataset: str | Path | None = None, *,
                        trace: bool = True, trace_limit: int | None = 500,
                        device: str = "cpu", progress: bool = False,
                        robot_limits: bool = False) -> dict:
    """Score a checkpoint on every split of a digit dataset and trace test predictions.

    Args:
        checkpoint: checkpoint folder written by :func:`ndp_il.training.loop.train`.
        dataset: digit dataset; default: the one the checkpoint was trained on.
        trace: run the MuJoCo tracer on test predictions.
        trace_limit: trace at most this many test samples (None: all).
        device: torch device for the forward passes.
        progress: progress bar for tracing.
        robot_limits: trace with the realistic servo torque limits (see
            :func:`trace_predictions`).
    """
    model, normalizer, config = load_model(checkpoint, device)
    dataset = Path(dataset) if dataset else trained_dataset(config, checkpoint)
    splits = load_digit_dataset(dataset)
    fps = float(read_layout(dataset).info["fps"])
    report: dict = {"model": config["model"], "checkpoint": str(checkpoint),
                    "dataset": str(dataset), "epoch": config.get("epoch"),
                    "seed": config.get("train_config", {}).get("seed")}
    results = {}
    for name, arrays in splits.items():
        if len(arrays):
            results[name] = predict_split(model, normalizer, arrays, device, fps)
            report[name] = results[name].summary()
    split = "test" if "test" in results else "train"
    if trace and split in results:
        count = len(splits[split]) if trace_limit is None else min(trace_limit, len(splits[split]))
        traced = trace_predictions(results[split].predicted_px[:count],
                                   splits[split].trajectory[:count], progress=progress,
                                   robot_limits=robot_limits)
        traced.pop("traced_px")
        report[f"{split}_mujoco"] = traced
    return report


def write_json(path: str | Path, payload: dict, overwrite: bool = False,
               inputs: list[str | Path | None] | tuple = ()) -> None:
    """Write a JSON report atomically (an existing file only with ``overwrite``)."""
    with atomic_output(path, overwrite=overwrite, kind=FILE, inputs=inputs) as tmp:
        tmp.write_text(json.dumps(payload, indent=2))


def comparison_table(reports: list[dict]) -> str:
    """Markdown table in the style of the paper's Table 2 (mean +- std over seeds)."""
    by_model: dict[str, list[dict]] = {}
    for report in reports:
        by_model.setdefault(report["model"], []).append(report)
    lines = ["| model | seeds | train px^2 | test px^2 | traced test px^2 | lag ms "
             "| saturated % | test RMS jerk px/s^3 (demos) | paper train / test |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def cell(values: list[float]) -> str:
        if not values:
            return "-"
        if len(values) == 1:
            return f"{values[0]:.2f}"
        return f"{np.mean(values):.2f} +- {np.std(values):.2f}"

    for name in [m for m in MODEL_ORDER if m in by_model] + \
            sorted(set(by_model) - set(MODEL_ORDER)):
        rows = by_model[name]
        train = [r["train"]["px2"] for r in rows if "train" in r]
        test = [r["test"]["px2"] for r in rows if "test" in r]
        traced = [r["test_mujoco"]["traced_vs_demo_px2"] for r in rows if "test_mujoco" in r]
        lag = [r["test_mujoco"]["lag_ms"] for r in rows if "test_mujoco" in r]
        saturated = [100 * r["test_mujoco"]["saturated_step_fraction"] for r in rows
                     if r.get("test_mujoco", {}).get("robot_limits")]
        jerk = [r["test"]["jerk_rms_px_s3"] for r in rows if "jerk_rms_px_s3" in r.get("test", {})]
        demo_jerk = [r["test"]["demo_jerk_rms_px_s3"] for r in rows
                     if "demo_jerk_rms_px_s3" in r.get("test", {})]
        jerk_cell = (f"{np.mean(jerk):.0f}" + (f" +- {np.std(jerk):.0f}" if len(jerk) > 1 else "")
                     + f" ({np.mean(demo_jerk):.0f})") if jerk else "-"
        paper = PAPER_TABLE2.get(name)
        lines.append(f"| {name} | {len(rows)} | {cell(train)} | {cell(test)} | {cell(traced)} | "
                     f"{cell(lag)} | {cell(saturated)} | {jerk_cell} | "
                     f"{f'{paper[0]} / {paper[1]}' if paper else '-'} |")
    return "\n".join(lines)


def per_class_table(reports: list[dict], split: str = "test") -> str:
    """Markdown table of the per-class test error of each model (mean over seeds)."""
    by_model: dict[str, list[dict]] = {}
    for report in reports:
        if split in report:
            by_model.setdefault(report["model"], []).append(report[split]["per_class_px2"])
    classes = sorted({c for rows in by_model.values() for row in rows for c in row}, key=int)
    lines = ["| model | " + " | ".join(classes) + " |", "|---|" + "---:|" * len(classes)]
    for name, rows in by_model.items():
        values = [np.mean([row[c] for row in rows if c in row]) for c in classes]
        lines.append(f"| {name} | " + " | ".join(f"{v:.2f}" for v in values) + " |")
    return "\n".join(lines)


def figure_rows(labels: np.ndarray, count: int) -> list[int]:
    """The digits a figure draws: the first of every class in class order, then the next ones."""
    first_of_class = [int(np.flatnonzero(labels == c)[0]) for c in np.unique(labels)]
    return (first_of_class + [i for i in range(len(labels)) if i not in first_of_class])[:count]


def figure_traced_digits(checkpoints: dict[str, str | Path], dataset: str | Path, out: str | Path,
                         *, count: int = 10, overwrite: bool = False) -> Path:
    """Figure 4 style PNG: input image | NDP | CNN | CNN-DMP traced paths on held-out digits.

    Args:
        checkpoints: model name -> checkpoint folder.
        dataset: digit dataset (the first ``count`` test digits are drawn, one per class first).
        out: PNG path.
        count: number of digits (rows; the default 10 shows every class once).
        overwrite: replace an existing PNG.
    """
    from matplotlib.figure import Figure

    splits = load_digit_dataset(dataset)
    arrays = splits.get("test") or splits["train"]
    rows = figure_rows(arrays.label, count)
    subset = arrays.subset(np.array(rows))
    names = [m for m in MODEL_ORDER if m in checkpoints] + \
        sorted(set(checkpoints) - set(MODEL_ORDER))
    traced = {}
    for name in names:
        model, normalizer, _ = load_model(checkpoints[name])
        prediction = predict_split(model, normalizer, subset)
        traced[name] = (trace_predictions(prediction.predicted_px, subset.trajectory)["traced_px"],
                        prediction.error_px2)
    # constrained layout keeps the suptitle above the column titles at any height (tight_layout
    # ignores it, and at 0.98 of a ten-row figure's height it ran into them)
    fig = Figure(figsize=(1.9 * (1 + len(names)), 1.9 * len(rows)), layout="constrained")
    axes = fig.subplots(len(rows), 1 + len(names))
    axes = np.atleast_2d(axes)
    for r in range(len(rows)):
        axes[r, 0].imshow(subset.image[r], cmap="gray", vmin=0, vmax=255)
        for c, name in enumerate(names, start=1):
            paths, errors = traced[name]
            ax = axes[r, c]
            ax.imshow(np.zeros((40, 40)), cmap="gray", vmin=0, vmax=1)
            ax.plot(subset.trajectory[r, :, 0], subset.trajectory[r, :, 1], color="0.45", lw=2.5)
            ax.plot(paths[r, :, 0], paths[r, :, 1], color="tab:orange", lw=1.4)
            ax.text(1, 38, f"{errors[r]:.2f}", color="white", fontsize=7)
            if r == 0:
                ax.set_title(name.upper(), fontsize=10)
        if r == 0:
            axes[r, 0].set_title("input", fontsize=10)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlim(-0.5, 39.5)
        ax.set_ylim(39.5, -0.5)
    fig.suptitle("held-out digits: demonstration (grey), traced by the MuJoCo pen robot (orange);"
                 " number = px^2 of the prediction", fontsize=8)
    with atomic_output(out, overwrite=overwrite, kind=FILE,
                       inputs=[*checkpoints.values(), dataset]) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return Path(out)
