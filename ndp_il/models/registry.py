"""Model registry: ``--model NAME`` is one lookup from a name to its class and config class."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from torch import nn

from ndp_il.errors import NdpError

MODEL_REGISTRY: dict[str, type[nn.Module]] = {}


def register_model(name: str) -> Callable[[type[nn.Module]], type[nn.Module]]:
    """Class decorator: make a model buildable by ``name``; the class must set ``config_class``."""

    def decorate(cls: type[nn.Module]) -> type[nn.Module]:
        if name in MODEL_REGISTRY:
            raise ValueError(f"model name {name!r} registered twice")
        cls.model_name = name
        MODEL_REGISTRY[name] = cls
        return cls

    return decorate


def model_class(name: str) -> type[nn.Module]:
    """The class registered as ``name``; :class:`NdpError` naming the choices otherwise."""
    if name not in MODEL_REGISTRY:
        raise NdpError(f"unknown model {name!r}; choose one of {', '.join(sorted(MODEL_REGISTRY))}")
    return MODEL_REGISTRY[name]


def build_model(name: str, config: Mapping[str, Any] | None = None) -> nn.Module:
    """Instantiate model ``name`` from a config mapping (unknown keys are refused)."""
    cls = model_class(name)
    return cls(cls.config_class.from_dict(config))
