"""Configuration dataclasses that reject unknown keys loudly (robomimic-style)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

from ndp_il.errors import NdpError

C = TypeVar("C", bound="StrictConfig")


@dataclasses.dataclass(frozen=True)
class StrictConfig:
    """Base of every config: ``from_dict`` refuses keys the dataclass does not declare."""

    @classmethod
    def from_dict(cls: type[C], values: Mapping[str, Any] | None = None, **overrides) -> C:
        """Build from a mapping (e.g. a checkpoint's JSON) plus keyword overrides."""
        merged = {**(values or {}), **overrides}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(merged) - known)
        if unknown:
            raise NdpError(f"{cls.__name__} has no option(s) {', '.join(unknown)}; "
                           f"known: {', '.join(sorted(known))}")
        converted = {}
        for f in dataclasses.fields(cls):
            if f.name in merged:
                value = merged[f.name]
                converted[f.name] = tuple(value) if isinstance(value, list) else value
        return cls(**converted)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict of the fields."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class DMPConfig(StrictConfig):
    """The DMP of a model's output (paper constants as defaults)."""

    n_basis: int = 30
    n_steps: int = 300
    alpha_z: float = 25.0
    alpha_x: float = 1.0
    tau: float = 1.0
    kernel: str = "gaussian"
