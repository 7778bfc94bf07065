"""Model registry: ``--model NAME`` is one lookup from a name and a data kind to a class.

A name may have one class per kind of dataset (``digits``: image -> pen trajectory;
``robot``: observation ``s`` -> action ``a``), so ``--model ndp`` trains the image NDP on a digit
dataset and the replanning NDP policy on a collected robot dataset. Which kind a dataset is
comes from its features (:func:`ndp_il.data.kind.dataset_kind`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from torch import nn

from ndp_il.core.errors import NdpError

KINDS = ("digits", "robot")
MODEL_REGISTRY: dict[str, dict[str, type[nn.Module]]] = {}
"""``name -> kind -> class``."""


def register_model(name: str, kind: str) -> Callable[[type[nn.Module]], type[nn.Module]]:
    """Class decorator: make a model buildable by ``(name, kind)``; it must set ``config_class``."""
    if kind not in KINDS:
        raise ValueError(f"unknown model kind {kind!r}")

    def decorate(cls: type[nn.Module]) -> type[nn.Module]:
        if kind in MODEL_REGISTRY.get(name, {}):
            raise ValueError(f"model name {name!r} registered twice for {kind}")
        cls.model_name = name
        cls.kind = kind
        MODEL_REGISTRY.setdefault(name, {})[kind] = cls
        return cls

    return decorate


def models_for(kind: str) -> list[str]:
    """The model names that can train on a ``kind`` dataset."""
    return sorted(name for name, kinds in MODEL_REGISTRY.items() if kind in kinds)


def model_class(name: str, kind: str | None = None) -> type[nn.Module]:
    """The class registered as ``name`` for ``kind`` (None: any kind, the first registered).

    Raises:
        NdpError: for an unknown name, or a model that cannot use a ``kind`` dataset (one line
            naming the models that can).
    """
    if name not in MODEL_REGISTRY:
        raise NdpError(f"unknown model {name!r}; choose one of {', '.join(sorted(MODEL_REGISTRY))}")
    kinds = MODEL_REGISTRY[name]
    if kind is None:
        return next(iter(kinds.values()))
    if kind not in kinds:
        other = ", ".join(sorted(kinds))
        raise NdpError(f"model {name!r} cannot use a {kind} dataset (it is a model for {other} "
                       f"datasets); models for {kind}: {', '.join(models_for(kind))}")
    return kinds[kind]


def build_model(name: str, config: Mapping[str, Any] | None = None, kind: str = "digits",
                **context: Any) -> nn.Module:
    """Instantiate model ``name`` for ``kind`` from a config mapping (unknown keys refused).

    ``context`` carries what a robot policy needs from its dataset (``task``).
    """
    cls = model_class(name, kind)
    return cls(cls.config_class.from_dict(config), **context)
