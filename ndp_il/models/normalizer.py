"""The normaliser a checkpoint carries: per-feature affine maps fitted on the training split.

Notation: a feature ``v`` (a digit pen position ``y`` in px, a robot observation ``s``) is
normalised per component as ``(v - mean) / std``; ``std`` is floored at ``1e-6`` so that a
constant component (a fixed goal, an unused dimension) maps to 0 instead of dividing by zero.
Digits normalise ``"position"`` (``y`` in px); robot policies normalise ``"observation"``
(``s``). The map is stored as ``normalization.json`` in the checkpoint folder so that a model is
always run with the statistics it was trained with.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ndp_il.core.errors import NdpError

NORMALIZATION_FILE = "normalization.json"
MIN_STD = 1e-6
# normalization.json of checkpoints written before the general normaliser (digits only)
_LEGACY_KEYS = ("position_mean_px", "position_std_px")


@dataclass(frozen=True)
class Normalizer:
    """Per-component ``(mean, std)`` of named features."""

    stats: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = field(default_factory=dict)

    @classmethod
    def fit(cls, **features: np.ndarray) -> Normalizer:
        """Fit every feature ``name=array`` (the last axis holds the components)."""
        stats = {}
        for name, values in features.items():
            values = np.asarray(values, dtype=np.float64)
            flat = values.reshape(-1, values.shape[-1])
            if not np.isfinite(flat).all():
                raise NdpError(f"cannot normalise {name}: it contains NaN or inf")
            stats[name] = (tuple(flat.mean(0).tolist()),
                           tuple(np.maximum(flat.std(0), MIN_STD).tolist()))
        return cls(stats)

    def _pair(self, name: str, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if name not in self.stats:
            raise NdpError(f"the normaliser has no statistics of {name!r} "
                           f"(it has {', '.join(sorted(self.stats)) or 'none'})")
        mean, std = self.stats[name]
        return like.new_tensor(mean), like.new_tensor(std)

    def normalize(self, name: str, values: torch.Tensor) -> torch.Tensor:
        """``(values - mean) / std`` of feature ``name``."""
        mean, std = self._pair(name, values)
        return (values - mean) / std

    def denormalize(self, name: str, values: torch.Tensor) -> torch.Tensor:
        """``values * std + mean`` of feature ``name``."""
        mean, std = self._pair(name, values)
        return values * std + mean

    def to_dict(self) -> dict:
        """JSON-ready ``{name: {"mean": [...], "std": [...]}}``."""
        return {name: {"mean": list(mean), "std": list(std)}
                for name, (mean, std) in self.stats.items()}

    def save(self, folder: Path) -> None:
        """Write ``normalization.json`` into ``folder``."""
        (Path(folder) / NORMALIZATION_FILE).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, folder: str | Path) -> Normalizer:
        """Read ``normalization.json`` from ``folder`` (also the older digits-only layout)."""
        path = Path(folder) / NORMALIZATION_FILE
        try:
            data = json.loads(path.read_text())
            if all(key in data for key in _LEGACY_KEYS):
                return cls({"position": (tuple(data[_LEGACY_KEYS[0]]),
                                         tuple(data[_LEGACY_KEYS[1]]))})
            stats = {}
            for name, entry in data.items():
                mean, std = tuple(map(float, entry["mean"])), tuple(map(float, entry["std"]))
                if len(mean) != len(std) or not all(s > 0 for s in std):
                    raise ValueError(f"{name}: mean/std lengths differ or std <= 0")
                stats[name] = (mean, std)
            return cls(stats)
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError,
                AttributeError) as err:
            raise NdpError(f"{folder}: unreadable {NORMALIZATION_FILE} ({err})") from None
