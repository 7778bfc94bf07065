"""BC vs DART vs DAgger on the robot tasks (issue: compounding error), resumable.

The study, its protocol and notation: :mod:`ndp_il.studies.compounding` (``--help`` for the
options).

    python tools/run_compounding.py --out runs/compounding [--tasks throw push ...] [--jobs 2]
    python tools/run_compounding.py --out runs/compounding --no-run    # the report only
"""

from ndp_il.studies.compounding import main

if __name__ == "__main__":
    raise SystemExit(main())
