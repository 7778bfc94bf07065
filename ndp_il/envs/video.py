"""MP4 files of rendered episodes (H.264 through PyAV, the encoder lerobot's stack ships).

Frames are ``(H, W, 3)`` uint8 RGB at the task's control rate; odd sides are cropped by one
pixel because yuv420p needs even ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np


def write_mp4(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Encode ``frames`` to ``path`` (H.264, yuv420p, ``fps`` frames per second)."""
    import av

    if len(frames) == 0:
        raise ValueError("no frames to encode")
    height, width = (frames[0].shape[0] // 2) * 2, (frames[0].shape[1] // 2) * 2
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264", rate=max(1, round(fps)))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"crf": "23", "preset": "veryfast"}
        for frame in frames:
            image = np.ascontiguousarray(np.asarray(frame, dtype=np.uint8)[:height, :width, :3])
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return Path(path)
