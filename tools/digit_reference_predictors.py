"""Image-free reference predictors for the digit test split: what a model must beat.

The study, its protocol and notation: :mod:`ndp_il.studies.digit_reference` (``--help`` for the
options).

    python tools/digit_reference_predictors.py --dataset datasets/digits
"""

from ndp_il.studies.digit_reference import main

if __name__ == "__main__":
    raise SystemExit(main())
