"""Start-up time of the ``ndp-il`` command line: ``--help`` and argument errors.

Declaring the parser must not import torch, lerobot or MuJoCo (they load only when a command
runs), so that ``ndp-il --help``, every subcommand's ``--help`` and an argument error answer in
under 0.5 s. Prints the median wall time of a fresh process for each, over ``--repeats`` runs,
and whether the target is met.

Usage::

    python tools/bench_cli.py [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

from ndp_il.cli import build_parser
from ndp_il.cli.args import iter_parsers

TARGET_S = 0.5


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
    if args.json:
        print(json.dumps({"rows": rows, "slowest_s": worst, "target_met": worst < TARGET_S}))


if __name__ == "__main__":
    main()
