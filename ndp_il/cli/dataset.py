"""``ndp-il dataset``: look at, check, plot and convert LeRobot datasets.

Actions (nested subcommands), each taking ``--seed`` like every ndp-il command (unused here)::

    ndp-il dataset info PATH [--json]
    ndp-il dataset validate PATH                  exit 0 "OK: ...", or the problems and exit 1
    ndp-il dataset plot PATH --out FILE.png [--episodes 0,3,5 | 0:8] [--overwrite]
    ndp-il dataset export PATH --format hdf5 --out FILE.hdf5 [--valid-fraction F] [--overwrite]
    ndp-il dataset import FILE.hdf5 --out PATH [--overwrite] [--fps N] [--task T]

A dataset is a folder of episodes (trajectories ``y`` of frames, one value per feature); the
HDF5 files use robomimic's layout (:mod:`ndp_il.data.hdf5`). Bad input raises
:class:`ndp_il.errors.NdpError` (one line, exit 2 through :func:`ndp_il.cli.main`).
"""

from __future__ import annotations

import argparse
import json

from ndp_il.atomic import FILE, FOLDER, OutputSpec
from ndp_il.cli.args import add_output, add_seed, float_in, int_in
from ndp_il.errors import NdpError

FORMATS = ("hdf5",)
EXIT_INVALID = 1


def _add_seed(parser: argparse.ArgumentParser) -> None:
    add_seed(parser, help_text="random seed (unused; every command takes one)")


def add_dataset(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il dataset {info,validate,plot,export,import}``."""
    p = subparsers.add_parser("dataset", help="inspect, validate, plot, export/import datasets",
                              description="Look at and convert LeRobot v3.0 datasets.")
    actions = p.add_subparsers(dest="dataset_command", metavar="ACTION")
    actions.required = True

    a = actions.add_parser("info", help="episodes, frames, features, tasks, splits, stats",
                           description="Summarise a LeRobot dataset.")
    a.add_argument("path", help="dataset folder")
    a.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_seed(a)

    a = actions.add_parser("validate", help="check files, columns, values and episode ranges",
                           description="Check a dataset; exit 0 if valid, 1 with the problems.")
    a.add_argument("path", help="dataset folder")
    _add_seed(a)

    a = actions.add_parser("plot", help="PNG of a few episodes",
                           description="Digit datasets: images with their pen paths; robot "
                                       "datasets: state/action curves.")
    a.add_argument("path", help="dataset folder")
    add_output(a, OutputSpec(FILE, inputs=("path",), default="outputs/{path_name}.png"),
               "PNG to write")
    a.add_argument("--episodes", default=None,
                   help="episodes, e.g. '0,3,5' or '0:8' (default: the first 16 images or "
                        "3 curve episodes)")
    _add_seed(a)

    a = actions.add_parser("export", help="write a dataset to another format (hdf5)",
                           description="Export a LeRobot dataset, e.g. to robomimic HDF5.")
    a.add_argument("path", help="dataset folder")
    a.add_argument("--format", default="hdf5", help="output format: hdf5 (default)")
    add_output(a, OutputSpec(FILE, inputs=("path",)), "file to write", required=True)
    a.add_argument("--valid-fraction", type=float_in(0.0, 1.0, low_open=True), default=None,
                   help="hdf5: mask/valid = the last ceil(F x episodes) demos, mask/train = "
                        "the others (default: the dataset's splits)")
    _add_seed(a)

    a = actions.add_parser("import", help="read a robomimic HDF5 file into a LeRobot dataset",
                           description="Import an HDF5 file (robomimic layout) as a LeRobot "
                                       "v3.0 dataset; files from 'export' come back exactly.")
    a.add_argument("file", help="HDF5 file")
    add_output(a, OutputSpec(FOLDER, inputs=("file",)), "dataset folder to write",
               required=True)
    a.add_argument("--fps", type=int_in(1, 10_000), default=None,
                   help="frames per second (default: the exported dataset's, or 20)")
    a.add_argument("--task", default=None,
                   help="task of every episode of a foreign file (default: env_args env_name)")
    _add_seed(a)
    return p


def _run_info(args: argparse.Namespace) -> int:
    from ndp_il.data.info import dataset_info, render_info

    summary = dataset_info(args.path)
    print(json.dumps(summary, indent=2) if args.json else render_info(summary))
    return 0


def _run_validate(args: argparse.Namespace) -> int:
    from ndp_il.data.reader import read_layout
    from ndp_il.data.validate import validate_dataset

    problems = validate_dataset(args.path)
    if problems:
        print(f"{args.path}: {len(problems)} problem(s):")
        for line in problems:
            print(f"  - {line}")
        return EXIT_INVALID
    layout = read_layout(args.path)
    print(f"OK: {args.path}: {layout.num_episodes} episodes, {layout.info['total_frames']} "
          f"frames, {len(layout.features)} features")
    return 0


def _run_plot(args: argparse.Namespace) -> int:
    from ndp_il.data.plot import plot_dataset

    out = plot_dataset(args.path, args.out, episodes=args.episodes, overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


def _run_export(args: argparse.Namespace) -> int:
    if args.format.lower() not in FORMATS:
        raise NdpError(f"unknown --format {args.format!r}; supported: {', '.join(FORMATS)}")
    from ndp_il.data.hdf5 import export_hdf5

    out = export_hdf5(args.path, args.out, overwrite=args.overwrite, progress=True,
                      valid_fraction=args.valid_fraction)
    print(f"wrote {out}")
    return 0


def _run_import(args: argparse.Namespace) -> int:
    from ndp_il.data.hdf5 import import_hdf5

    out = import_hdf5(args.file, args.out, overwrite=args.overwrite, progress=True,
                      fps=args.fps, task=args.task)
    print(f"wrote {out}")
    return 0


ACTIONS = {"info": _run_info, "validate": _run_validate, "plot": _run_plot,
           "export": _run_export, "import": _run_import}


def run_dataset(args: argparse.Namespace) -> int:
    """Run ``ndp-il dataset ACTION``; 0 on success, 1 when ``validate`` finds problems."""
    action = ACTIONS.get(getattr(args, "dataset_command", None))
    if action is None:
        raise NdpError(f"unknown dataset action {getattr(args, 'dataset_command', None)!r}; "
                       f"one of {', '.join(ACTIONS)}")
    return action(args)
