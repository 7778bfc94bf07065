"""Digit data efficiency: test px^2 of every model at 100 ... 10,000 training digits.

The study, its protocol and notation: :mod:`ndp_il.studies.digit_data_efficiency`
(``--help`` for the options).

    python tools/digit_data_efficiency.py --dataset datasets/digits --out runs/digit_efficiency \
        --tuning runs/tune_digits/tuning.json --reuse-full runs/tune_digits/final
"""

from ndp_il.studies.digit_data_efficiency import main

if __name__ == "__main__":
    raise SystemExit(main())
