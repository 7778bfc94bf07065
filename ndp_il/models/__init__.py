"""Models, built by name and data kind from the registry: ``build_model(name, config, kind)``.

Digits (image -> pen trajectory): ``ndp``, ``cnn``, ``cnn-dmp``. Robots (``s -> a``): ``mlp``,
``ndp``, ``cnn-dmp``, and ``cnn`` (camera frames). Each model is a small config dataclass
(unknown keys refused, every value checked) plus a :class:`~ndp_il.models.policy.Policy`
(``loss``, ``reset``, ``select_action``).
"""

from ndp_il.models import cnn, cnn_dmp, cnn_dmp_policy, mlp, ndp, ndp_policy  # noqa: F401
from ndp_il.models.registry import (
    MODEL_REGISTRY,
    build_model,
    model_class,
    models_for,
    register_model,
)

__all__ = ["MODEL_REGISTRY", "build_model", "model_class", "models_for", "register_model"]
