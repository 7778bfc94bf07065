"""Seeds: the one range every command accepts, and one call that seeds every generator.

A seed is an integer in ``[0, MAX_SEED]`` for every command, so that one seed means the same
thing everywhere: NumPy's legacy seeding and Gymnasium's resets refuse negative seeds, and
``MAX_SEED = 2**31 - 1`` leaves room for the per-episode seeds ``seed + i`` of collection and
evaluation.
"""

from __future__ import annotations

import random
from typing import TYPE_CHECKING

from ndp_il.core.errors import OptionError, param

if TYPE_CHECKING:
    import torch

MAX_SEED = 2**31 - 1


def check_seed(seed: int, name: str = "seed") -> int:
    """Return ``seed`` if it is an integer in ``[0, MAX_SEED]``, else raise NdpError."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise OptionError(f"{param(name)} must be an integer from 0 to {MAX_SEED}, got {seed!r}")
    return seed


def seed_everything(seed: int) -> torch.Generator:
    """Seed Python, NumPy and torch with ``seed``; return a fresh torch generator seeded too."""
    import numpy as np
    import torch

    check_seed(seed)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)
