"""``ndp-il compare``: Table 2 and a Figure 4 PNG over several digit checkpoints."""

from __future__ import annotations

import argparse
import os

from ndp_il.cli.args import (
    add_output,
    add_seed,
    announce,
    int_in,
)
from ndp_il.core.atomic import FOLDER, OutputSpec
from ndp_il.core.errors import NdpError


def add_compare(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il compare``."""
    p = subparsers.add_parser("compare", help="Table 2 and Figure 4 for several checkpoints",
                              description="Evaluate checkpoints (several seeds per model allowed) "
                                          "and write a Table 2 style table and a Figure 4 PNG.")
    p.add_argument("--checkpoints", nargs="+", required=True, help="checkpoint folders")
    p.add_argument("--dataset", default=None, help="digit dataset (default: the training one)")
    add_output(p, OutputSpec(FOLDER, inputs=("checkpoints", "dataset"),
                             default="outputs/compare"), "folder for table.md, reports, PNG")
    p.add_argument("--trace-limit", type=int_in(0), default=500,
                   help="test digits traced per model (0 = all)")
    p.add_argument("--robot-limits", action="store_true",
                   help="trace with realistic servo torque limits (1.5 / 0.75 N m) and report "
                        "how often they saturate")
    add_seed(p)
    return p


def run_compare(args: argparse.Namespace) -> int:
    """Run ``ndp-il compare``."""
    from pathlib import Path

    from ndp_il.core.inputs import peek_checkpoint, peek_dataset

    seen: dict[str, str] = {}
    for checkpoint in args.checkpoints:
        if peek_checkpoint(checkpoint)["kind"] != "digits":
            raise NdpError(f"compare scores digit checkpoints; {checkpoint} is a robot policy "
                           f"(evaluate it with ndp-il eval, or a grid with ndp-il report)")
        real = os.path.realpath(checkpoint)
        if real in seen:
            raise NdpError(f"--checkpoints names {seen[real]} twice (as {checkpoint}): one run "
                           f"would count as two seeds")
        seen[real] = checkpoint
    if args.dataset is not None:
        peek_dataset(args.dataset)
    announce(f"compare: loading {len(args.checkpoints)} checkpoints")
    from ndp_il.core.atomic import atomic_output
    from ndp_il.evaluation.digits import (
        comparison_table,
        evaluate_checkpoint,
        figure_traced_digits,
        per_class_table,
        write_json,
    )

    out = Path(args.out)
    inputs = [*args.checkpoints, args.dataset]
    reports = [evaluate_checkpoint(c, args.dataset, trace_limit=args.trace_limit or None,
                                   robot_limits=args.robot_limits)
               for c in args.checkpoints]
    table = comparison_table(reports) + "\n\nPer-class test px^2:\n\n" + per_class_table(reports)
    first = {}
    for report in reports:
        first.setdefault(report["model"], report["checkpoint"])
    with atomic_output(out, overwrite=args.overwrite, kind=FOLDER, inputs=inputs) as tmp:
        tmp.mkdir()
        write_json(tmp / "reports.json", {"reports": reports})
        (tmp / "table.md").write_text(table + "\n")
        figure_traced_digits(first, args.dataset or reports[0]["dataset"],
                             tmp / "traced_digits.png")
    print(table)
    print(f"wrote {out / 'table.md'}, {out / 'reports.json'} and {out / 'traced_digits.png'}")
    return 0
