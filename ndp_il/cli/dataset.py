"""``ndp-il dataset``: look at, check, plot and convert LeRobot datasets.

Actions (nested subcommands), each taking ``--seed`` like every ndp-il command (unused here)::

    ndp-il dataset info PATH [--json]
    ndp-il dataset validate PATH                  exit 0 "OK: ...", or the problems and exit 1
    ndp-il dataset stats PATH                     the stored statistics and their warnings
    ndp-il dataset stats PATH --recompute (--out NEW [--overwrite] | --in-place)
    ndp-il dataset plot PATH --out FILE.png [--episodes 0,3,5 | 0:8] [--overwrite]
    ndp-il dataset export PATH --format hdf5 --out FILE.hdf5 [--valid-fraction F] [--overwrite]
    ndp-il dataset import FILE.hdf5 --out PATH [--overwrite] [--fps N] [--task TASK]
    ndp-il dataset merge A B ... --out C [--overwrite]   shards -> one dataset, in seed order

A dataset is a folder of episodes (trajectories ``y`` of frames, one value per feature); the
HDF5 files use robomimic's layout (:mod:`ndp_il.data.hdf5`). Bad input raises
:class:`ndp_il.core.errors.NdpError` (one line, exit 2 through :func:`ndp_il.cli.main`).

``merge`` joins collections of one task with disjoint seed ranges (the shards of
``collect --shard I/N``) with LeRobot's ``aggregate_datasets`` (:mod:`ndp_il.data.merge`):
mismatched sources are refused in one line before anything is written.

``validate`` prints its problems (exit 1) and its warnings, one ``warning:`` line each, on
stdout; warnings alone (image statistics that lerobot 0.4.4's writer overflowed) keep exit 0,
since the dataset loads, but its normalisation would be wrong: ``stats --recompute`` fixes
them (:mod:`ndp_il.data.stats`), in a copy (``--out``, the guarded output path) or in place
(``--in-place`` replaces ``meta/stats.json`` atomically and nothing else).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ndp_il.cli.args import add_output, add_seed, announce, float_in, int_in
from ndp_il.core.atomic import FILE, FOLDER, OutputSpec
from ndp_il.core.errors import NdpError
from ndp_il.core.inputs import peek_dataset

FORMATS = ("hdf5",)
EXIT_INVALID = 1


def _add_seed(parser: argparse.ArgumentParser) -> None:
    add_seed(parser, help_text="random seed (unused; every command takes one)")


def add_dataset(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il dataset {info,validate,stats,plot,export,import,merge}``."""
    p = subparsers.add_parser("dataset", help="inspect, validate, fix statistics, plot, "
                                              "export/import, merge datasets",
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

    a = actions.add_parser("stats", help="show or recompute meta/stats.json",
                           description="Show a dataset's statistics and what is implausible "
                                       "in them, or recompute them exactly over every frame "
                                       "(lerobot's layout; images per channel in [0, 1]).")
    a.add_argument("path", help="dataset folder")
    a.add_argument("--recompute", action="store_true",
                   help="recompute the statistics over every frame and write them to --out "
                        "(a copy of the dataset) or --in-place")
    a.add_argument("--in-place", action="store_true",
                   help="with --recompute: replace PATH/meta/stats.json (atomically; nothing "
                        "else changes)")
    add_output(a, OutputSpec(FOLDER, inputs=("path",)),
               "with --recompute: folder for a copy of the dataset with the new statistics")
    _add_seed(a)

    a = actions.add_parser("plot", help="PNG of a few episodes",
                           description="Digit datasets: images with their pen paths; robot "
                                       "datasets: state/action curves (under the first "
                                       "frames when there is a camera).")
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
                   help="the task the file holds: refused when its env metadata names "
                        "another (an export's recorded task, else env_args env_name); for a "
                        "foreign file also every episode's task text (default: env_name)")
    _add_seed(a)

    a = actions.add_parser("merge", help="join collected datasets (shards) into one",
                           description="Join datasets collected with `ndp-il collect --shard "
                                       "I/N` (or collections of one task with disjoint seed "
                                       "ranges) with LeRobot's aggregate_datasets, in the "
                                       "order of their seeds; the sources are checked first "
                                       "(task, fps, features, camera and image format, "
                                       "disjoint seeds, finished and valid) and the result is "
                                       "validated before it is swapped in.")
    a.add_argument("datasets", nargs="+", help="the datasets to merge, in any order")
    add_output(a, OutputSpec(FOLDER, inputs=("datasets",)), "merged dataset folder",
               required=True)
    _add_seed(a)
    return p


def _run_info(args: argparse.Namespace) -> int:
    from ndp_il.data.info import dataset_info, render_info

    summary = dataset_info(args.path)
    print(json.dumps(summary, indent=2) if args.json else render_info(summary))
    return 0


def _run_validate(args: argparse.Namespace) -> int:
    from ndp_il.data.reader import read_layout
    from ndp_il.data.validate import check_dataset

    report = check_dataset(args.path)
    warned = f"; {len(report.warnings)} warning(s):" if report.warnings else ""
    if report.problems:
        print(f"{args.path}: {len(report.problems)} problem(s):")
        for line in report.problems:
            print(f"  - {line}")
    else:
        layout = read_layout(args.path)
        print(f"OK: {args.path}: {layout.num_episodes} episodes, "
              f"{layout.info['total_frames']} frames, {len(layout.features)} features{warned}")
    for line in report.warnings:
        print(f"  warning: {line}")
    return EXIT_INVALID if report.problems else 0


def _run_stats(args: argparse.Namespace) -> int:
    if not args.recompute:
        if args.out is not None or args.in_place:
            raise NdpError("--out and --in-place write recomputed statistics: add --recompute")
        from ndp_il.data.info import render_stats

        print(render_stats(args.path))
        return 0
    if args.in_place and (args.out is not None or args.overwrite):
        raise NdpError("--in-place contradicts --out/--overwrite: --in-place replaces "
                       "meta/stats.json of PATH, --out writes a copy")
    if not args.in_place and args.out is None:
        raise NdpError("--recompute needs --out NEW (a copy of the dataset) or --in-place "
                       "(replace its meta/stats.json)")
    from ndp_il.data.stats import recompute_stats

    out = recompute_stats(args.path, args.out, in_place=args.in_place, overwrite=args.overwrite)
    where = f"{out}/meta/stats.json" if args.in_place else str(out)
    print(f"wrote {where}: statistics recomputed over every frame")
    return 0


def _run_plot(args: argparse.Namespace) -> int:
    peek_dataset(args.path)
    announce(f"dataset plot: {args.path} -> {args.out}")
    from ndp_il.data.plot import plot_dataset

    out = plot_dataset(args.path, args.out, episodes=args.episodes, overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


def _run_export(args: argparse.Namespace) -> int:
    if args.format.lower() not in FORMATS:
        raise NdpError(f"unknown --format {args.format!r}; supported: {', '.join(FORMATS)}")
    peek_dataset(args.path)
    announce(f"dataset export: {args.path} -> {args.out} (loading lerobot)")
    from ndp_il.data.hdf5 import export_hdf5

    out = export_hdf5(args.path, args.out, overwrite=args.overwrite, progress=True,
                      valid_fraction=args.valid_fraction)
    print(f"wrote {out}")
    return 0


def _run_import(args: argparse.Namespace) -> int:
    if not Path(args.file).exists():
        raise NdpError(f"HDF5 file {args.file} does not exist")
    if not Path(args.file).is_file():
        raise NdpError(f"{args.file} is not a file")
    announce(f"dataset import: {args.file} -> {args.out} (loading lerobot)")
    from ndp_il.data.hdf5 import import_hdf5

    out = import_hdf5(args.file, args.out, overwrite=args.overwrite, progress=True,
                      fps=args.fps, task=args.task)
    print(f"wrote {out}")
    return 0


def _run_merge(args: argparse.Namespace) -> int:
    import sys

    from ndp_il.data.merge import check_names

    check_names(args.datasets)
    for path in args.datasets:
        peek_dataset(path)
    announce(f"dataset merge: {len(args.datasets)} datasets -> {args.out} (loading lerobot)")
    from ndp_il.data.merge import merge_datasets

    summary = merge_datasets(args.datasets, args.out, overwrite=args.overwrite)
    ranges = ", ".join(f"{low}..{high - 1}" for low, high in summary["seed_ranges"])
    print(f"wrote {summary['out']}: {summary['episodes']} episodes ({summary['frames']} "
          f"frames) from {len(summary['sources'])} datasets, seeds {ranges}")
    if summary["missing_shards"]:
        print(f"note: shard(s) {', '.join(summary['missing_shards'])} of the collection are "
              f"not in the merge", file=sys.stderr)
    return 0


ACTIONS = {"info": _run_info, "validate": _run_validate, "stats": _run_stats, "plot": _run_plot,
           "export": _run_export, "import": _run_import, "merge": _run_merge}


def run_dataset(args: argparse.Namespace) -> int:
    """Run ``ndp-il dataset ACTION``; 0 on success, 1 when ``validate`` finds problems."""
    action = ACTIONS.get(getattr(args, "dataset_command", None))
    if action is None:
        raise NdpError(f"unknown dataset action {getattr(args, 'dataset_command', None)!r}; "
                       f"one of {', '.join(ACTIONS)}")
    return action(args)
