"""ndp-il: Neural Dynamic Policies (Bahl et al., NeurIPS 2020) for imitation learning.

A network predicts the parameters (basis weights ``w``, goal ``g``) of a dynamic movement
primitive and the differentiable DMP layer (:mod:`ndp_il.dmp`) integrates them from the start
``y0`` into a trajectory ``y``. Importing the package makes Hugging Face libraries (lerobot)
work offline: ``HF_HUB_OFFLINE=1`` is set unless the caller set it already; and MuJoCo renders
offscreen with EGL (``MUJOCO_GL=egl``, ``PYOPENGL_PLATFORM=egl`` unless set), which mujoco only
reads when it is first imported.
"""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

__version__ = "0.1.0"
