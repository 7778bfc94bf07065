"""Start-up time of the ``ndp-il`` command line: help, argument errors, bad inputs, first line.

Three targets, each the median wall time of a fresh process over ``--repeats`` runs:

1. ``ndp-il --help``, every subcommand's ``--help`` and an argument error answer in under
   0.5 s (declaring the parser imports no torch, lerobot or MuJoCo);
2. a missing or malformed input (dataset, checkpoint, HDF5 file, grid) is reported in under
   1 s: it is checked from the file tree and JSON before any heavy import;
3. a heavy command prints its first line (what it is loading) in under 1 s: the time from
   the start of the process to the first line on stdout.

Usage::

    python tools/bench_cli.py [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ndp_il.cli import build_parser
from ndp_il.cli.args import iter_parsers

TARGET_S = 0.5
INPUT_TARGET_S = 1.0
FIRST_LINE_TARGET_S = 1.0


def median_wall_seconds(argv: list[str], repeats: int) -> tuple[float, int]:
    """Median wall time of ``python -m ndp_il.cli ARGV`` and its exit status."""
    times, code = [], 0
    for _ in range(repeats):
        start = time.perf_counter()
        result = subprocess.run([sys.executable, "-m", "ndp_il.cli", *argv],
                                capture_output=True)
        times.append(time.perf_counter() - start)
        code = result.returncode
    return statistics.median(times), code


def first_line_seconds(argv: list[str], repeats: int) -> float:
    """Median time from the start of ``python -m ndp_il.cli ARGV`` to its first stdout line."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        process = subprocess.Popen([sys.executable, "-m", "ndp_il.cli", *argv],
                                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        process.stdout.readline()
        times.append(time.perf_counter() - start)
        process.kill()
        process.communicate()
    return statistics.median(times)


def bad_inputs(root: Path) -> list[list[str]]:
    """Commands whose input is missing or malformed (inputs made under ``root``)."""
    bad_dataset = root / "bad_dataset"
    (bad_dataset / "meta").mkdir(parents=True)
    (bad_dataset / "meta" / "info.json").write_text("{not json")
    bad_checkpoint = root / "bad_checkpoint"
    bad_checkpoint.mkdir()
    (bad_checkpoint / "config.json").write_text("{not json")
    (bad_checkpoint / "model.safetensors").write_bytes(b"")
    missing = str(root / "missing")
    return [["train", "--model", "ndp", "--dataset", missing, "--out", str(root / "o1")],
            ["train", "--model", "mlp", "--dataset", str(bad_dataset), "--out",
             str(root / "o2")],
            ["eval", "--checkpoint", missing],
            ["eval", "--checkpoint", str(bad_checkpoint)],
            ["compare", "--checkpoints", missing, "--out", str(root / "o3")],
            ["collect", "--task", "pick", "--out", missing, "--resume"],
            ["dataset", "export", missing, "--out", str(root / "o4.hdf5")],
            ["dataset", "import", str(root / "missing.hdf5"), "--out", str(root / "o5")],
            ["dataset", "plot", str(bad_dataset), "--out", str(root / "o6.png")],
            ["report", "--grid", "", "--no-run"]]


def heavy_commands(root: Path) -> list[list[str]]:
    """Commands that load torch, lerobot or MuJoCo, with valid inputs."""
    return [["synth-digits", "--num", "20", "--out", str(root / "h1"), "--overwrite"],
            ["train", "--model", "cnn", "--dataset", str(root / "digits"), "--out",
             str(root / "h2"), "--epochs", "1", "--overwrite"],
            ["eval", "--checkpoint", str(root / "ck"), "--no-trace"],
            ["collect", "--task", "pick", "--episodes", "1", "--max-steps", "2", "--out",
             str(root / "h3"), "--overwrite"],
            ["dmp-demo", "--out", str(root / "h4.png"), "--overwrite"]]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true", help="end with one JSON line")
    args = parser.parse_args(argv)

    cases = [["--help"]]
    cases += [[*path, "--help"] for path, _ in iter_parsers(build_parser())]
    cases += [["train", "--model", "ndp", "--lr", "inf"], ["dmp-demo", "--n-steps", "0"],
              ["collect", "--task", "pick", "--seed", "-1"]]
    rows = []
    for case in cases:
        seconds, code = median_wall_seconds(case, args.repeats)
        rows.append({"command": "ndp-il " + " ".join(case), "median_s": seconds, "exit": code})
        print(f"{rows[-1]['command']:<58}{seconds:>8.3f} s   exit {code}")
    worst = max(row["median_s"] for row in rows)
    verdict = "MET" if worst < TARGET_S else "MISSED"
    print(f"slowest {worst:.3f} s; target < {TARGET_S} s: {verdict}")
    summary = {"rows": rows, "slowest_s": worst, "target_met": worst < TARGET_S}

    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        print("\nmissing or malformed inputs (wall time to the one-line error):")
        input_rows = []
        for case in bad_inputs(root):
            seconds, code = median_wall_seconds(case, args.repeats)
            shown = " ".join(case).replace(folder, "TMP")
            input_rows.append({"command": "ndp-il " + shown, "median_s": seconds, "exit": code})
            print(f"  ndp-il {shown[:70]:<72}{seconds:>7.3f} s   exit {code}")
        input_worst = max(row["median_s"] for row in input_rows)
        print(f"slowest {input_worst:.3f} s; target < {INPUT_TARGET_S} s: "
              f"{'MET' if input_worst < INPUT_TARGET_S else 'MISSED'}")

        print("\nheavy commands (time to their first line):")
        subprocess.run([sys.executable, "-m", "ndp_il.cli", "synth-digits", "--num", "20",
                        "--out", str(root / "digits")], capture_output=True, check=True)
        subprocess.run([sys.executable, "-m", "ndp_il.cli", "train", "--model", "cnn",
                        "--dataset", str(root / "digits"), "--out", str(root / "ck"),
                        "--epochs", "1"], capture_output=True, check=True)
        first_rows = []
        for case in heavy_commands(root):
            seconds = first_line_seconds(case, args.repeats)
            shown = " ".join(case).replace(folder, "TMP")
            first_rows.append({"command": "ndp-il " + shown, "first_line_s": seconds})
            print(f"  ndp-il {shown[:70]:<72}{seconds:>7.3f} s")
        first_worst = max(row["first_line_s"] for row in first_rows)
        print(f"slowest {first_worst:.3f} s; target < {FIRST_LINE_TARGET_S} s: "
              f"{'MET' if first_worst < FIRST_LINE_TARGET_S else 'MISSED'}")
    summary.update(inputs=input_rows, inputs_slowest_s=input_worst,
                   inputs_target_met=input_worst < INPUT_TARGET_S, first_lines=first_rows,
                   first_line_slowest_s=first_worst,
                   first_line_target_met=first_worst < FIRST_LINE_TARGET_S)
    if args.json:
        print(json.dumps(summary))


if __name__ == "__main__":
    main()
