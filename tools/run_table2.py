"""The paper's Table 2 / Figure 4 on the synthetic digits: 3 models x N seeds, resumable.

The study, its protocol and notation: :mod:`ndp_il.studies.table2` (``--help`` for the
options).

    python tools/run_table2.py --dataset datasets/digits --out checkpoints/table2 \
        [--seeds 0 1 2] [--epochs 71] [--jobs 2] [--device cpu]
"""

from ndp_il.studies.table2 import main

if __name__ == "__main__":
    raise SystemExit(main())
