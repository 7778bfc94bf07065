"""The DMP part of the model configs; the checked base class is :mod:`ndp_il.core.config`.

DMP notation: ``n_basis`` = N basis functions, ``n_steps`` = T Euler steps, ``alpha_z``
(``beta_z = alpha_z / 4``), ``alpha_x``, ``tau``.
"""

from __future__ import annotations

import dataclasses

from ndp_il.core.config import MAX_BASIS, MAX_STEPS, StrictConfig, option
from ndp_il.dmp.basis import KERNELS

__all__ = ["MAX_BASIS", "MAX_STEPS", "DMPConfig", "StrictConfig", "option"]


@dataclasses.dataclass(frozen=True)
class DMPConfig(StrictConfig):
    """The DMP of a model's output (paper constants as defaults)."""

    n_basis: int = option(30, low=1, high=MAX_BASIS)
    n_steps: int = option(300, low=1, high=MAX_STEPS)
    alpha_z: float = option(25.0, low=0.0, low_open=True)
    alpha_x: float = option(1.0, low=0.0, low_open=True)
    tau: float = option(1.0, low=0.0, low_open=True)
    kernel: str = option("gaussian", choices=KERNELS)
