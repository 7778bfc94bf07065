"""The top floor: experiments that chain the stages (the demo, Table 1, the DMP picture).

Each study runs collection, training and evaluation (in process or as ``ndp-il``
subprocesses) and writes tables and figures; nothing below imports a study.
"""
