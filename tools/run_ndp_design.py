"""The robot NDP's design study on validation episodes (``ndp_il/studies/ndp_design.py``).

    python tools/run_ndp_design.py                         # all tasks, variants, 100 and 10 demos
    python tools/run_ndp_design.py --tasks throw push --variants default nn ensemble
    python tools/run_ndp_design.py --dry-run               # the planned runs, nothing run
    python tools/run_ndp_design.py --no-run                # the report from what is finished
    python tools/run_ndp_design.py --resume-from docs/results/ndp_design.json  # next session

Run it again to continue a stopped study: finished runs are kept.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ndp_il.core.errors import NdpError
from ndp_il.studies.ndp_design import (
    ONE_AT_A_TIME,
    VARIANT_NAMES,
    DesignSettings,
    check_settings,
    describe,
    restore,
    run_study,
    write_report,
)
from ndp_il.studies.table1 import TASKS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/ndp_design")
    parser.add_argument("--demos", default="datasets/demos_design",
                        help="folder of n<count>/<task> demonstration sets (collected if missing)")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--variants", nargs="+", default=list(ONE_AT_A_TIME),
                        help=f"default: every single change; also: "
                             f"{', '.join(n for n in VARIANT_NAMES if n not in ONE_AT_A_TIME)}")
    parser.add_argument("--confirm", nargs="+", default=[],
                        help="variants also trained with --confirm-seeds (the default and the "
                             "NN beside them)")
    parser.add_argument("--confirm-seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--demo-counts", type=int, nargs="+", default=[100, 10])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    parser.add_argument("--seed", type=int, default=0, help="first demonstration seed")
    parser.add_argument("--episodes", type=int, default=50, help="validation episodes per run")
    parser.add_argument("--eval-seed", type=int, default=500_000,
                        help="first validation seed")
    parser.add_argument("--epochs", type=int, default=71, help="epochs at 100 demonstrations")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--dry-run", action="store_true", help="print the planned runs")
    parser.add_argument("--no-run", action="store_true", help="only write the report")
    parser.add_argument("--resume-from", default=None,
                        help="a committed results.json: its finished runs are not run again")
    args = parser.parse_args(argv)
    settings = DesignSettings(out=Path(args.out), demos=Path(args.demos),
                              tasks=tuple(args.tasks), variants=tuple(args.variants),
                              demo_counts=tuple(args.demo_counts), seeds=tuple(args.seeds),
                              confirm=tuple(args.confirm),
                              confirm_seeds=tuple(args.confirm_seeds),
                              episodes=args.episodes, eval_seed=args.eval_seed,
                              epochs=args.epochs, jobs=args.jobs, demo_seed=args.seed)
    try:
        check_settings(settings)
        if args.resume_from:
            print(f"restored {restore(settings, Path(args.resume_from))} finished runs from "
                  f"{args.resume_from}")
        if args.dry_run:
            for row in describe(settings):
                print(json.dumps(row))
            return 0
        results = (write_report(settings) if args.no_run else
                   run_study(settings))
    except NdpError as err:
        print(f"run_ndp_design: error: {err}", file=sys.stderr)
        return 2
    print((Path(args.out) / "design.md").read_text(), end="")
    print(f"wrote {args.out}/design.md, design.png, results.json "
          f"({len(results['runs'])} runs, {len(results['missing'])} not finished)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
