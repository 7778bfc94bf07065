"""The top floor: experiments that chain the stages (the demo, Table 1, the DMP picture).

The digit studies live here too: Table 2, the tuning protocol, data efficiency,
generalisation and the reference predictors. Each study runs collection, training and
evaluation (in process or as ``ndp-il`` subprocesses) and writes tables and figures; nothing
below imports a study. A study's command line is its module's ``main(argv)``;
``tools/<name>.py`` is a thin script that calls it.
"""
