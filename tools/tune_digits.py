"""The fair tuning protocol for the digit models: the same budget each, chosen on validation.

The study, its protocol and notation: :mod:`ndp_il.studies.digit_tuning` (``--help`` for the
options).

    python tools/tune_digits.py --dataset datasets/digits --out runs/tune_digits
"""

from ndp_il.studies.digit_tuning import main

if __name__ == "__main__":
    raise SystemExit(main())
