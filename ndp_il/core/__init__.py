"""The ground floor every stage stands on: errors, strict configs, seeds, guarded outputs.

Standard library (and numpy) only, so that the command line can check its inputs and outputs
before torch, lerobot or MuJoCo are imported. Nothing here imports another ``ndp_il`` room.
"""
