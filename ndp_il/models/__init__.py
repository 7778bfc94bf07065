"""Models, built by name and data kind from the registry: ``build_model(name, config, kind)``.

Digits (image -> pen trajectory): ``ndp``, ``cnn``, ``cnn-dmp``. Robots (``s -> a``): ``mlp``,
``ndp``, ``cnn-dmp``, and ``cnn`` (camera frames). Each model is a small config dataclass
(unknown keys refused, every value checked) plus a :class:`~ndp_il.models.policy.Policy`
(``loss``, ``reset``, ``select_action``).
"""

from ndp_il.models.registry import (
    DECLARED,
    KINDS,
    build_model,
    model_class,
    model_names,
    models_for,
    register_model,
)

__all__ = ["DECLARED", "KINDS", "MODEL_REGISTRY", "build_model", "model_class", "model_names",
           "models_for", "register_model"]


def __getattr__(name: str):
    """``MODEL_REGISTRY`` with every model module imported (the package itself stays light)."""
    if name == "MODEL_REGISTRY":
        from ndp_il.models import registry

        registry.load_models()
        return registry.MODEL_REGISTRY
    raise AttributeError(f"module 'ndp_il.models' has no attribute {name!r}")
