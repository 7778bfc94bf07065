"""Digit models on test sets they never saw in training: shifted styles written by synth-digits.

Each set is ``ndp-il synth-digits --test-fraction 0 --seed SEED`` with one style option moved
beyond the training distribution (rotation, scale, stroke width, image noise) plus one set from
the training distribution itself (the same style, a seed the training data did not use). Every
checkpoint predicts every digit of every set; the table gives the paper's px^2 per model and
set (mean +- std over the checkpoints of a model, when there are several seeds) and the PNG
draws it. Sets already written are reused (resumable).

Protocol: the training distribution is rotation 0-8 deg, ``|scale - 1|`` 0-0.1, stroke 2.6 px,
no image noise (:class:`ndp_il.data.digits.DigitStyle`'s defaults); each set in :data:`SETS`
moves one of them (``--num`` digits, seed ``--seed``, 7 by default, where the training digits
used 0) and is written once under ``<out>/sets/<name>`` (spaces as underscores).

Notation: px^2 is the paper's metric (squared error of the 40x40-frame trajectory, averaged
over points, coordinates and digits, :func:`ndp_il.evaluation.digits.predict_split`);
``--checkpoints`` takes ``model=path`` items, several paths of one model being its seeds.

    python tools/digit_generalisation.py --checkpoints ndp=runs/table2/ndp-seed0 \
        cnn=runs/table2/cnn-seed0 cnn-dmp=runs/table2/cnn-dmp-seed0 --out runs/generalisation
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ndp_il.core.progress import progress_bar

# name -> synth-digits options (the training distribution: rotation 0-8 deg, |scale - 1| 0-0.1,
# stroke 2.6 px, no noise)
SETS: dict[str, dict] = {
    "training style": {},
    "rotation 8-20 deg": {"min_rotation_deg": 8.0, "max_rotation_deg": 20.0},
    "scale 0.10-0.25": {"min_scale": 0.10, "max_scale": 0.25},
    "thin stroke 1.6 px": {"stroke_width_px": 1.6},
    "thick stroke 3.6 px": {"stroke_width_px": 3.6},
    "noise std 20": {"noise_std": 20.0},
}


def parse_checkpoints(items: list[str]) -> dict[str, list[Path]]:
    """``model=path`` items -> per model its checkpoint paths, in the order given."""
    models: dict[str, list[Path]] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"--checkpoints takes model=path, got {item!r}")
        models.setdefault(name, []).append(Path(path))
    return models


def main(argv: list[str] | None = None) -> int:
    """The command line (``tools/digit_generalisation.py``): sets, predictions, report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", nargs="+", required=True, help="model=checkpoint ...")
    parser.add_argument("--num", type=int, default=1000, help="digits per set (1000)")
    parser.add_argument("--seed", type=int, default=7,
                        help="seed of the sets (7; the training digits used 0)")
    parser.add_argument("--out", default="runs/generalisation")
    args = parser.parse_args(argv)

    from ndp_il.data.digit_dataset import load_digit_dataset, write_digit_dataset
    from ndp_il.data.digits import DigitStyle
    from ndp_il.evaluation.digits import predict_split
    from ndp_il.studies.study_steps import write_text
    from ndp_il.training.checkpoint import load_model

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models = parse_checkpoints(args.checkpoints)
    sets = {}
    for name, options in progress_bar(SETS.items(), desc="test sets", unit="set"):
        root = out / "sets" / name.replace(" ", "_")
        if not root.exists():
            write_digit_dataset(root, num=args.num, seed=args.seed, test_fraction=0.0,
                                style=DigitStyle(**options), progress=False)
        sets[name] = load_digit_dataset(root)["train"]
    results: dict[str, dict[str, list[float]]] = {}
    for model, paths in models.items():
        for path in progress_bar(paths, desc=f"predict {model}", unit="checkpoint"):
            loaded, normalizer, _ = load_model(path, "cpu")
            for name, arrays in sets.items():
                px2 = float(predict_split(loaded, normalizer, arrays).error_px2.mean())
                results.setdefault(model, {}).setdefault(name, []).append(px2)

    def cell(values: list[float]) -> str:
        return f"{np.mean(values):.2f}" + (f" +- {np.std(values):.2f}" if len(values) > 1 else "")

    lines = ["| model | checkpoints | " + " | ".join(SETS) + " |",
             "|---|---:|" + "---:|" * len(SETS)]
    for model, by_set in results.items():
        lines.append(f"| {model} | {len(models[model])} | "
                     + " | ".join(cell(by_set[name]) for name in SETS) + " |")
    table = "\n".join(lines)
    print(table)
    write_text(out / "generalisation.md", table + "\n")
    payload = {"num": args.num, "seed": args.seed, "sets": SETS,
               "checkpoints": {m: [str(p) for p in ps] for m, ps in models.items()},
               "px2": results}
    write_text(out / "generalisation.json", json.dumps(payload, indent=2))
    plot(results, out / "generalisation.png")
    print(f"wrote {out / 'generalisation.md'}, .json and .png")
    return 0


def plot(results: dict[str, dict[str, list[float]]], path: Path) -> None:
    """px^2 per set, a bar per model (mean +- std over its checkpoints), log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ndp_il.studies.study_steps import save_png

    names = list(SETS)
    width = 0.8 / max(1, len(results))
    fig, ax = plt.subplots(figsize=(10, 4))
    for k, (model, by_set) in enumerate(results.items()):
        means = [np.mean(by_set[n]) for n in names]
        stds = [np.std(by_set[n]) for n in names]
        ax.bar(np.arange(len(names)) + (k - (len(results) - 1) / 2) * width, means, width,
               yerr=stds, label=model, capsize=3)
    ax.set_xticks(np.arange(len(names)), names, rotation=15, fontsize=8)
    ax.set_ylabel("px^2 (paper's metric)")
    ax.set_yscale("log")
    ax.set_title("digit models on test sets outside the training distribution")
    ax.legend()
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
