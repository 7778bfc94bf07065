"""Model registry: ``--model NAME`` is one lookup from a name and a data kind to a class.

A name may have one class per kind of dataset (``digits``: image -> pen trajectory;
``robot``: observation ``s`` -> action ``a``), so ``--model ndp`` trains the image NDP on a digit
dataset and the replanning NDP policy on a collected robot dataset. Which kind a dataset is
comes from its features (:func:`ndp_il.data.robot_dataset.dataset_kind`).
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from ndp_il.core.errors import NdpError

if TYPE_CHECKING:  # torch loads with the models, not with their names
    from torch import nn

KINDS = ("digits", "robot")
DECLARED: dict[str, tuple[str, ...]] = {
    "digits": ("ndp", "cnn", "cnn-dmp"),  # image -> pen trajectory y from y0
    "robot": ("mlp", "ndp", "cnn-dmp", "cnn"),  # observation s -> actions a
}
"""The model names of each kind: the one list the command line offers (read without torch);
a model class registers one of them."""
MODEL_REGISTRY: dict[str, dict[str, type[nn.Module]]] = {}
"""``name -> kind -> class``, filled when the model modules are imported (:func:`load_models`)."""
_INFRASTRUCTURE = {"registry", "config", "policy", "backbones", "normalizer", "digit_base",
                   "robot_base"}


def model_names(kind: str | None = None) -> list[str]:
    """The declared model names (of ``kind``; None: of any kind), without importing torch."""
    kinds = KINDS if kind is None else (kind,)
    return sorted({name for k in kinds for name in DECLARED[k]})


def check_model_name(name: str) -> None:
    """Refuse (one line) a name no model declares, without importing torch."""
    if name not in model_names():
        raise NdpError(f"unknown model {name!r}; choose one of {', '.join(model_names())}")


def load_models() -> None:
    """Import every model module of this package (each registers its classes); idempotent."""
    import ndp_il.models as package

    for module in pkgutil.iter_modules(package.__path__):
        if module.name not in _INFRASTRUCTURE:
            importlib.import_module(f"ndp_il.models.{module.name}")


def register_model(name: str, kind: str) -> Callable[[type[nn.Module]], type[nn.Module]]:
    """Class decorator: make a model buildable by ``(name, kind)``; it must set ``config_class``."""
    if kind not in KINDS:
        raise ValueError(f"unknown model kind {kind!r}")
    if name not in DECLARED[kind]:
        raise ValueError(f"model {name!r} for {kind} is not declared: add it to "
                         f"ndp_il.models.registry.DECLARED")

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
    return model_names(kind)


def model_class(name: str, kind: str | None = None) -> type[nn.Module]:
    """The class registered as ``name`` for ``kind`` (None: any kind, the first registered).

    Raises:
        NdpError: for an unknown name, or a model that cannot use a ``kind`` dataset (one line
            naming the models that can).
    """
    check_model_name(name)
    load_models()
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
