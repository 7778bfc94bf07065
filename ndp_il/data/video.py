"""Camera streams as LeRobot v3.0 ``video`` features: MP4 encoding and decoding with PyAV.

Notation: a stream is ``n`` frames ``(n, H, W, 3)`` uint8 RGB at ``fps`` frames per second.
A video file ``videos/<key>/chunk-XXX/file-XXX.mp4`` holds consecutive episodes back to back:
frame ``k`` of an episode is at time ``from_timestamp + k / fps`` in it, where
``from_timestamp`` (and ``to_timestamp``, where the next episode starts) come from the
episode table's ``videos/<key>/from_timestamp`` / ``to_timestamp`` columns.

Encoding uses lerobot 0.4.4's own choices: its default codec ``libsvtav1`` (AV1) through
``resolve_vcodec``, ``pix_fmt`` ``yuv420p``, a keyframe every ``g = 2`` frames and ``crf 30``
through ``_get_codec_options``, and the frame loop of its ``encode_video_frames``, fed from
memory instead of from PNG files written to disk and read back (the MP4 bytes are the same:
tested). Episode files are joined with lerobot's ``concatenate_video_files`` (stream copy, no
re-encoding).

Decoding uses PyAV directly (its wheels bundle FFmpeg; torchcodec needs system FFmpeg
libraries and is not installed): seek to the keyframe at or before an episode's first frame, decode
until its last, place every decoded frame by its time stamp.

SVT-AV1 crashes the whole process (SIGFPE) on very narrow frames and refuses very flat ones
(``docs/benchmarks.md``), so video features are refused below :data:`MIN_VIDEO_SIDE` px
on either side. SVT-AV1's banner on
stderr is silenced (``SVT_LOG=1``, errors only) unless ``SVT_LOG`` is set.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ndp_il.core.errors import NdpError

os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 reads it when an encoder starts

VCODEC = "libsvtav1"  # lerobot 0.4.4's default (LeRobotDataset.create, encode_video_frames)
PIX_FMT = "yuv420p"
GOP = 2
CRF = 30
MIN_VIDEO_SIDE = 32
VIDEO_COLUMNS = ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
TIME_TOLERANCE_S = 1e-4  # lerobot's default tolerance_s


def video_columns(key: str) -> list[str]:
    """The episode-table columns lerobot writes for video feature ``key``."""
    return [f"videos/{key}/{name}" for name in VIDEO_COLUMNS]


def check_video_feature(key: str, feature: Mapping) -> None:
    """Raise :class:`NdpError` unless ``feature`` can be encoded: ``(H, W, 3)``, both >= 32."""
    shape = tuple(feature.get("shape", ()))
    if len(shape) != 3 or shape[-1] != 3:
        raise NdpError(f"video feature {key!r} must have shape (height, width, 3), got {shape}")
    if min(shape[:2]) < MIN_VIDEO_SIDE:
        raise NdpError(f"video feature {key!r} is {shape[0]}x{shape[1]} px; video needs at "
                       f"least {MIN_VIDEO_SIDE}x{MIN_VIDEO_SIDE} (store it as an image feature)")


def _quiet_libav() -> None:
    """FFmpeg's own log at errors only (the concat muxer prints a line per file otherwise)."""
    import av.logging

    av.logging.set_level(av.logging.ERROR)


def encode_frames(frames: np.ndarray, path: str | Path, fps: int) -> None:
    """Encode ``(n, H, W, 3)`` uint8 frames into an MP4 file as lerobot 0.4.4 would.

    The same stream settings and frame loop as ``lerobot.datasets.video_utils.
    encode_video_frames`` with its defaults, reading the frames from memory.

    Args:
        frames: the frames, ``n >= 1``.
        path: the MP4 file to write (its folder must exist).
        fps: frames per second.
    """
    import av
    from lerobot.datasets.video_utils import _get_codec_options, resolve_vcodec

    _quiet_libav()
    vcodec = resolve_vcodec(VCODEC)
    with av.open(str(path), "w") as output:
        stream = output.add_stream(vcodec, fps, options=_get_codec_options(vcodec, GOP, CRF))
        stream.pix_fmt = PIX_FMT
        stream.height, stream.width = int(frames.shape[1]), int(frames.shape[2])
        for frame in frames:
            packet = stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(frame),
                                                              format="rgb24"))
            if packet:
                output.mux(packet)
        packet = stream.encode()  # flush the encoder
        if packet:
            output.mux(packet)


def join_videos(parts: Sequence[Path], out: Path) -> None:
    """Write the episode videos ``parts`` back to back into ``out`` (lerobot's stream copy)."""
    from lerobot.datasets.video_utils import concatenate_video_files

    _quiet_libav()
    concatenate_video_files(list(parts), out)


def video_duration_s(path: str | Path) -> float:
    """Duration of an MP4 file as lerobot measures it (``get_video_duration_in_s``)."""
    from lerobot.datasets.video_utils import get_video_duration_in_s

    return float(get_video_duration_in_s(path))


@dataclass(frozen=True)
class VideoProbe:
    """What a video file's header says: frame size and duration (s)."""

    height: int
    width: int
    duration_s: float


def probe_video(path: str | Path) -> VideoProbe:
    """Open ``path`` and read its first video stream's size and duration.

    Raises:
        NdpError: when the file cannot be read or holds no video stream.
    """
    import av

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise NdpError(f"{path} holds no video stream")
            stream = container.streams.video[0]
            if stream.duration is not None:
                duration = float(stream.duration * stream.time_base)
            else:
                duration = float((container.duration or 0) / av.time_base)
            return VideoProbe(int(stream.height), int(stream.width), duration)
    except (av.FFmpegError, OSError) as err:
        raise NdpError(f"cannot read video {path}: {_first_line(err)}") from None


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def decode_frames(path: str | Path, start_s: float, count: int, fps: int,
                  shape: Sequence[int] | None = None) -> np.ndarray:
    """Decode the ``count`` frames at ``start_s + k / fps`` (``k = 0 .. count - 1``).

    Args:
        path: the MP4 file.
        start_s: time of the first frame in the file (an episode's ``from_timestamp``).
        count: number of frames.
        fps: frames per second of the stream.
        shape: expected ``(H, W, 3)``; a differing frame raises :class:`NdpError`.

    Returns:
        ``(count, H, W, 3)`` uint8 RGB frames.

    Raises:
        NdpError: when the file cannot be read, or a frame is missing or has another shape.
    """
    import av

    frames: np.ndarray | None = None
    found = np.zeros(count, dtype=bool)
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            offset = int(max(0.0, start_s - TIME_TOLERANCE_S) / stream.time_base)
            container.seek(offset, stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                if frame.time is None:
                    continue
                position = (frame.time - start_s) * fps
                k = round(position)
                if abs(position - k) > TIME_TOLERANCE_S * fps or k < 0:
                    continue
                if k >= count:
                    break
                image = frame.to_ndarray(format="rgb24")
                if shape is not None and tuple(image.shape) != tuple(shape):
                    raise NdpError(f"{path}: frames are {tuple(image.shape)}, the feature says "
                                   f"{tuple(shape)}")
                if frames is None:
                    frames = np.empty((count, *image.shape), dtype=np.uint8)
                frames[k] = image
                found[k] = True
    except (av.FFmpegError, OSError, IndexError) as err:
        raise NdpError(f"cannot decode video {path}: {_first_line(err)}") from None
    if not found.all():
        first = start_s + int(np.argmin(found)) / fps
        raise NdpError(f"{path}: no frame at {first:.4f} s ({int(count - found.sum())} of "
                       f"{count} frames from {start_s:.4f} s missing)")
    if frames is None:
        return np.empty((0, *(shape or (0, 0, 3))), dtype=np.uint8)
    return frames
