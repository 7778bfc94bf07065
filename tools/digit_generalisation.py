"""Digit models on test sets with styles shifted beyond the training distribution.

The study, its protocol and notation: :mod:`ndp_il.studies.digit_generalisation`
(``--help`` for the options).

    python tools/digit_generalisation.py --checkpoints ndp=runs/table2/ndp-seed0 \
        cnn=runs/table2/cnn-seed0 cnn-dmp=runs/table2/cnn-dmp-seed0 --out runs/generalisation
"""

from ndp_il.studies.digit_generalisation import main

if __name__ == "__main__":
    raise SystemExit(main())
