"""Models, built by name from the registry: ``build_model("ndp" | "cnn" | "cnn-dmp", config)``.

Each model is a small config dataclass (unknown keys refused) plus an ``nn.Module``.
"""

from ndp_il.models import cnn, cnn_dmp, ndp  # noqa: F401  (register the models)
from ndp_il.models.registry import MODEL_REGISTRY, build_model, model_class, register_model

__all__ = ["MODEL_REGISTRY", "build_model", "model_class", "register_model"]
