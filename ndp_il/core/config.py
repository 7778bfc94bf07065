"""Configuration dataclasses that reject unknown keys and wrong values loudly (robomimic-style).

Torch-free, so that ``ndp-il --help`` stays fast; the DMP config is in
:mod:`ndp_il.models.config`.

Every field is checked when a config is built, from JSON (``from_dict``) or in code: its type
(``bool`` is not an ``int``; an ``int`` is accepted for a ``float`` field; floats must be
finite; ``X | None`` fields also take None) and the range or choices declared with
:func:`option`. A bad value is one
:class:`~ndp_il.core.errors.NdpError` line that names the option, e.g. ``NDPConfig.n_basis must be
an integer >= 1, got -3``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

from ndp_il.core.errors import NdpError

C = TypeVar("C", bound="StrictConfig")

# Upper bounds that keep a DMP's cached impulse responses and a trajectory batch in memory:
# (T + 1) x (N + 3) float64 responses and (B, T + 1, D) outputs.
MAX_STEPS = 20_000
MAX_BASIS = 1_000


def option(default: Any, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, choices: Sequence[Any] | None = None) -> Any:
    """A dataclass field with a checked range or a set of allowed ``choices``.

    The range is ``low <= v <= high`` (``low < v`` if ``low_open``); either end may be None.
    """
    return dataclasses.field(default=default, metadata={
        "low": low, "high": high, "low_open": low_open,
        "choices": tuple(choices) if choices is not None else None})


def _type_name(kind: type) -> str:
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(
        kind, kind.__name__)


def _check_value(owner: str, name: str, kind: Any, value: Any, meta: Mapping[str, Any]) -> Any:
    """Return ``value`` converted to ``kind`` (int -> float) or raise NdpError."""
    label = f"{owner}.{name}"
    if typing.get_origin(kind) in (types.UnionType, typing.Union):  # ``X | None``: optional
        options = [k for k in typing.get_args(kind) if k is not type(None)]
        if value is None and len(options) < len(typing.get_args(kind)):
            return None
        kind = options[0]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    origin = typing.get_origin(kind)
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            raise NdpError(f"{label} must be a list, got {value!r}")
        value = tuple(value)
    elif kind in (int, float, str, bool):
        if isinstance(value, bool) and kind is not bool or not isinstance(value, kind):
            raise NdpError(f"{label} must be {_type_name(kind)}, got {value!r}")
        if kind is float and not math.isfinite(value):
            raise NdpError(f"{label} must be a finite number, got {value!r}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise NdpError(f"{label} must be one of {', '.join(map(str, choices))}, got {value!r}")
    low, high = meta.get("low"), meta.get("high")
    if low is not None or high is not None:
        below = low is not None and (value <= low if meta.get("low_open") else value < low)
        above = high is not None and value > high
        if below or above:
            bounds = []
            if low is not None:
                bounds.append(f"{'>' if meta.get('low_open') else '>='} {low:g}")
            if high is not None:
                bounds.append(f"<= {high:g}")
            raise NdpError(f"{label} must be {_type_name(kind)} {' and '.join(bounds)}, "
                           f"got {value!r}")
    return value


@dataclasses.dataclass(frozen=True)
class StrictConfig:
    """Base of every config: unknown keys are refused and every value is checked."""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = _check_value(type(self).__name__, f.name, hints[f.name],
                                 getattr(self, f.name), f.metadata)
            object.__setattr__(self, f.name, value)

    @classmethod
    def from_dict(cls: type[C], values: Mapping[str, Any] | None = None, **overrides) -> C:
        """Build from a mapping (e.g. a checkpoint's JSON) plus keyword overrides."""
        if values is not None and not isinstance(values, Mapping):
            raise NdpError(f"{cls.__name__} options must be a JSON object, got {values!r}")
        merged = {**(values or {}), **overrides}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(merged) - known)
        if unknown:
            raise NdpError(f"{cls.__name__} has no option(s) {', '.join(map(str, unknown))}; "
                           f"known: {', '.join(sorted(known))}")
        return cls(**merged)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict of the fields."""
        return dataclasses.asdict(self)
