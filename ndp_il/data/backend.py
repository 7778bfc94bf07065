"""How ndp-il talks to lerobot on a machine without network or system FFmpeg.

- Offline: ``import ndp_il`` sets ``HF_HUB_OFFLINE=1`` (unless set), so a complete local
  dataset ``root`` loads without the Hub.
- Video decoding: lerobot defaults to torchcodec whenever the package is *installed*, even when
  its shared libraries cannot load (no system FFmpeg). The environment therefore does not
  install torchcodec (``pyproject.toml``), so lerobot's own default is PyAV, whose wheels
  bundle FFmpeg, and ``LeRobotDataset(repo_id, root=...)`` works as it is. Where a user adds
  torchcodec with the system FFmpeg it needs, :func:`video_backend` picks it if it loads.
"""

from __future__ import annotations

import functools
import importlib


@functools.lru_cache(maxsize=1)
def torchcodec_loads() -> bool:
    """True when ``torchcodec`` imports with its native libraries."""
    try:
        importlib.import_module("torchcodec.decoders")
    except Exception:  # noqa: BLE001 - any failure to load means "not usable"
        return False
    return True


def video_backend() -> str:
    """Video backend for ``LeRobotDataset``: ``torchcodec`` if it loads, else ``pyav``."""
    return "torchcodec" if torchcodec_loads() else "pyav"
