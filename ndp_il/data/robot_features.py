"""Which features of a robot dataset a policy reads, which it ignores, and which it refuses.

One decision for both faces of a robot policy: ``ndp-il train`` (the data module) and the
LeRobot plugin (``lerobot-train --policy.type=ndp``) call :func:`choose_features` with the
dataset's features and accept or refuse the same datasets with the same one-line reasons;
only the option that names a camera differs (``--camera`` / ``--policy.input_features``).

Notation: ``s`` the observation, stored as ``observation.state`` and, optionally,
``observation.environment_state`` (:mod:`ndp_il.envs.observation_layout`), ``a`` the action.

Rules:

- ``observation.state`` and ``action`` are read and must be float vectors;
  ``observation.environment_state`` is read where present and must be one too. Other
  ``observation.*`` vectors (a bool flag, an int64 counter, another float vector) are
  ignored and named: a policy reads ``s`` as the two features above, as LeRobot's own
  policies do.
- A camera (a feature of dtype ``image`` or ``video``) is read by a policy with image inputs
  (``inputs`` ``image``, or ``auto`` with a camera); with two or more the option must name
  one. A state policy ignores the cameras and says so.
- Actions named as steps (``delta...``) are refused for the DMP policies with ``y = a``
  (a DMP over absolute targets would integrate increments); an MLP takes them as they are.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ndp_il.core.errors import NdpError, param
from ndp_il.envs.observation_layout import (
    ACTION_KEY,
    CAMERA_PREFIX,
    ENVIRONMENT_KEY,
    STATE_KEY,
    ObservationLayout,
)
from ndp_il.envs.policy_spec import check_absolute_actions

FLOAT_DTYPES = ("float32", "float64")
CAMERA_DTYPES = ("image", "video")


@dataclass(frozen=True)
class FeatureUse:
    """What a policy reads of a dataset (see the module docstring).

    Attributes:
        layout: How ``s`` is stored (the task's split or whole layout, or the features').
        camera: The camera feature read, or None.
        used: The features read, inputs first, the action last.
        ignored: Each ``observation.*`` feature not read, with the reason.
    """

    layout: ObservationLayout
    camera: str | None
    used: tuple[str, ...]
    ignored: dict[str, str] = field(default_factory=dict)

    def summary(self, model: str, shapes: Mapping[str, Any] | None = None) -> str:
        """One line: ``ndp reads observation.state (29), ...; ignores ...``."""
        def named(key: str) -> str:
            shape = None if shapes is None else _shape(shapes.get(key))
            return f"{key} {shape}" if shape else key

        line = f"{model} reads {', '.join(named(key) for key in self.used)}"
        if self.ignored:
            line += "; ignores " + ", ".join(f"{key} ({why})" for key, why in
                                              self.ignored.items())
        return line


def cameras_of(features: Mapping[str, Any]) -> list[str]:
    """The camera features (dtype ``image`` or ``video``), in the dataset's order."""
    return [key for key, feature in features.items() if _dtype(feature) in CAMERA_DTYPES]


def choose_features(features: Mapping[str, Any], spec=None, *, model: str, dmp: bool,
                    inputs: str, y: str = "auto", camera: str | None = None,
                    camera_option: str | None = None) -> FeatureUse:
    """Decide which features ``model`` reads (see the module docstring).

    Args:
        features: The dataset's features (``info.json``: dtype, shape, names).
        spec: The dataset's task (:class:`~ndp_il.envs.registry.TaskSpec`), or None.
        model: The model's name, for the messages.
        dmp: Whether the model integrates a DMP over the actions (``ndp``, ``cnn-dmp``).
        inputs: ``state``, ``image`` or ``auto`` (image where the dataset has a camera).
        y: The model's ``y`` option (``auto``, ``task``, ``action``).
        camera: The camera to read (a feature key or the name after ``observation.images.``),
            or None: the only one.
        camera_option: The marked option that names a camera on this face (:func:`param`),
            for the message; None: ``param('camera')``.

    Raises:
        NdpError: One line naming the feature and the problem.
    """
    for key in (STATE_KEY, ACTION_KEY):
        if key not in features:
            raise NdpError(f"a robot policy needs {STATE_KEY!r} and {ACTION_KEY!r}; the "
                           f"dataset has no {key!r}")
    read = [key for key in (STATE_KEY, ENVIRONMENT_KEY) if key in features]
    for key in (*read, ACTION_KEY):
        _check_float_vector(key, features[key])
    layout = ObservationLayout.of_dataset(features, spec)
    cameras = cameras_of(features)
    camera_option = camera_option or param("camera")
    chosen = _camera(cameras, camera, camera_option)
    images = inputs == "image" or (inputs == "auto" and bool(cameras))
    ignored = {}
    if images:
        if not cameras:
            raise NdpError(f"model {model!r} with image inputs needs a dataset with a camera "
                           f"stream (collect with {param('video', True)}); this one has state only")
        if chosen is None:
            raise NdpError(f"the dataset has {len(cameras)} cameras ({', '.join(cameras)}) and "
                           f"{model} reads one: name it with {camera_option}")
        ignored.update({key: f"{model} reads one camera, {chosen}" for key in cameras
                        if key != chosen})
    else:
        chosen = None
        why = f"{model} reads the state" + (" (inputs=image reads a camera)"
                                            if inputs == "state" and model != "cnn-dmp" else "")
        ignored.update({key: why for key in cameras})
    for key, feature in features.items():
        if key.startswith("observation.") and key not in read and key not in cameras:
            kind = "not a float vector" if not _is_float_vector(feature) else \
                f"not {STATE_KEY} or {ENVIRONMENT_KEY}"
            ignored[key] = f"{_dtype(feature)}, {kind}"
    if dmp and (spec is None or y == "action"):
        check_absolute_actions(_names(features[ACTION_KEY]), spec)
    used = (*read, *([chosen] if chosen else []), ACTION_KEY)
    return FeatureUse(layout, chosen, used, ignored)


def _camera(cameras: list[str], camera: str | None, option: str) -> str | None:
    if camera is None:
        return cameras[0] if len(cameras) == 1 else None
    key = camera if camera.startswith(CAMERA_PREFIX) or camera in cameras \
        else CAMERA_PREFIX + camera
    if key not in cameras:
        raise NdpError(f"{option} {camera}: the dataset has no such camera (it has "
                       f"{', '.join(cameras) or 'none'})")
    return key


def _dtype(feature: Any) -> str | None:
    if isinstance(feature, Mapping):
        return feature.get("dtype")
    return getattr(feature, "dtype", None)


def _shape(feature: Any) -> tuple[int, ...] | None:
    if feature is None:
        return None
    shape = feature.get("shape") if isinstance(feature, Mapping) else getattr(feature, "shape",
                                                                              None)
    return None if shape is None else tuple(int(n) for n in shape)


def _is_float_vector(feature: Any) -> bool:
    shape = _shape(feature) or ()
    return _dtype(feature) in FLOAT_DTYPES and len(shape) == 1 and shape[0] >= 1


def _check_float_vector(key: str, feature: Any) -> None:
    if not _is_float_vector(feature):
        raise NdpError(f"{key!r} must be a float32 or float64 vector, it is "
                       f"{_dtype(feature)} of shape {_shape(feature)}")


def _names(feature: Mapping[str, Any]) -> list[str]:
    names = feature.get("names") if isinstance(feature, Mapping) else None
    if isinstance(names, dict):  # LeRobot also writes {"axes": [...]} / {"motors": [...]}
        names = next(iter(names.values()), None)
    return [str(n) for n in names] if isinstance(names, list) else []
