"""Synthetic handwritten digits with their pen paths ("S-MNIST"-like), our own design.

Every sample is a 40x40 grayscale image of a digit together with the pen trajectory that
wrote it.  Each digit 0..9 has hand-designed key points (:data:`DIGIT_TEMPLATES`) along ONE
continuous pen path.  A sample is made by

1. jittering the key points (Gaussian, ``DigitStyle.jitter_px``),
2. applying ONE random affine transform to them (rotation, isotropic scale, shear along x,
   translation; uniform within the ``DigitStyle`` maxima, about the frame centre),
3. interpolating a smooth curve through them (centripetal Catmull-Rom; a key point written
   twice in a row is a sharp corner where the curve is split),
4. resampling that curve by arc length with the minimum-jerk time profile
   ``s(t) = 10 t^3 - 15 t^4 + 6 t^5`` (pen at rest at both ends, fastest half-way),
5. rendering the image *from the resampled trajectory*, so ink and path agree: every pixel
   of a 5x supersampled canvas within half the stroke width of the path is ink (exact
   Euclidean distance transform to the path drawn with cv2), the canvas is area-downsampled
   (anti-aliasing) and lightly Gaussian-blurred.

Notation (the project's DMP notation):
    ``y``: the trajectory, ``(T + 1, 2) = (301, 2)`` points, coordinates ``(x, y)`` in px;
    ``y0 = y[0]``: first point (pen down); ``g = y[-1]``: last point (goal);
    ``T = 300`` steps, :data:`N_POINTS` ``= T + 1``.

Frame convention (exact):
    The image is ``(IMAGE_SIZE, IMAGE_SIZE) = (40, 40)``, indexed ``image[row, col]``.
    A trajectory point ``(x, y)`` uses image coordinates: ``x`` = column, ``y`` = row, with
    ``y`` pointing *down*.  The centre of pixel ``(row=r, col=c)`` is the point
    ``(x=c, y=r)``, so pixel ``(r, c)`` covers ``[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]`` and the
    whole frame spans ``[-0.5, 39.5]`` on both axes; its centre is ``(19.5, 19.5)``.  All
    trajectory points lie in ``[0, 39]`` (templates stay within about px 8..32, which keeps
    them inside even under the worst-case transform; a final clip guarantees it).
    Images are uint8, 0 = background, 255 = ink.

Determinism:
    :func:`synthesise_one` draws everything from ``np.random.default_rng([seed, index])``, so a
    sample depends only on ``(label, seed, index)`` and the style: not on how many samples
    are made or in which order / worker.  ``seed`` and ``index`` must be non-negative.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

N_POINTS = 301  # T + 1
IMAGE_SIZE = 40

_CENTRE = np.array([(IMAGE_SIZE - 1) / 2.0, (IMAGE_SIZE - 1) / 2.0])  # (19.5, 19.5)
_SUPERSAMPLE = 5  # render on a (200, 200) canvas, then area-downsample to (40, 40)
_SHIFT_BITS = 4  # cv2 fixed-point sub-pixel bits on the supersampled canvas
_SAMPLES_PER_SEGMENT = 24  # dense Catmull-Rom samples between two key points
_JITTER_CLIP = 3.0  # key-point jitter is clipped at +-3 std


@dataclass(frozen=True)
class DigitStyle:
    """Randomisation and rendering knobs of the generator.

    Attributes:
        jitter_px: std of the Gaussian jitter of every key point (px, clipped at 3 std).
        max_rotation_deg: rotation uniform in ``[-max, max]`` degrees about the frame centre.
        max_translation_px: x and y translation each uniform in ``[-max, max]`` px.
        max_scale: isotropic scale factor uniform in ``[1 - max, 1 + max]``.
        max_shear: horizontal shear ``x += k * (y - 19.5)`` with ``k`` uniform in ``[-max, max]``.
        stroke_width_px: stroke width of the rendered ink (px of the 40x40 frame).
        blur_sigma_px: std of the Gaussian blur applied after rendering (px); 0 disables it.
        min_rotation_deg: the rotation's magnitude is at least this (uniform in
            ``[min, max]``, either sign); 0 (the default) keeps the draws of the plain range.
            With ``min`` at the training ``max``, a test set rotated beyond training.
        min_scale: the same for the scale's deviation from 1: ``|factor - 1|`` uniform in
            ``[min_scale, max_scale]``.
        noise_std: std of Gaussian noise added to the rendered image (0..255 units, then
            rounded and clipped), drawn after the path so the trajectory is unchanged.
    """

    jitter_px: float = 0.6
    max_rotation_deg: float = 8.0
    max_translation_px: float = 3.0
    max_scale: float = 0.10
    max_shear: float = 0.10
    stroke_width_px: float = 2.6
    blur_sigma_px: float = 0.6
    min_rotation_deg: float = 0.0
    min_scale: float = 0.0
    noise_std: float = 0.0

    def __post_init__(self) -> None:
        for name, value in dataclasses.asdict(self).items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"digit style {name} must be a finite number >= 0, got {value}")
        if self.min_rotation_deg > self.max_rotation_deg or self.min_scale > self.max_scale:
            raise ValueError(f"digit style ranges must have min <= max: rotation "
                             f"{self.min_rotation_deg}..{self.max_rotation_deg} deg, scale "
                             f"{self.min_scale}..{self.max_scale}")
        if self.max_scale >= 1 or self.stroke_width_px <= 0:
            raise ValueError(f"digit style needs max_scale < 1 and stroke_width_px > 0, got "
                             f"{self.max_scale} and {self.stroke_width_px}")


# Key points in the 40x40 px frame, (x, y) with y down; consecutive equal rows = sharp corner.
_RAW_TEMPLATES: dict[int, list[tuple[float, float]]] = {
    # oval, started at the top and drawn counter-clockwise (left first), slightly overlapping
    0: [(20.5, 8.0), (14.8, 10.5), (12.3, 20.0), (14.5, 29.0), (20.0, 32.0), (25.5, 29.5),
        (27.8, 20.0), (26.0, 11.0), (20.0, 8.0), (16.5, 9.5)],
    # small up-stroke to the top, then a slightly slanted straight line down
    1: [(16.0, 12.5), (18.5, 10.0), (21.5, 8.0), (21.5, 8.0), (20.0, 20.0), (18.5, 32.0)],
    # hook over the top, diagonal down to the bottom-left, flat base to the right
    2: [(13.0, 13.5), (15.0, 10.0), (19.0, 8.0), (23.5, 8.5), (26.5, 11.5), (26.5, 15.5),
        (24.0, 19.5), (19.5, 24.0), (13.0, 31.5), (13.0, 31.5), (20.5, 31.7), (28.0, 31.5)],
    # two bumps meeting at a cusp in the middle
    3: [(13.0, 11.0), (17.0, 8.3), (22.0, 8.0), (25.8, 10.5), (25.8, 15.0), (22.5, 18.5),
        (18.0, 19.8), (18.0, 19.8), (23.5, 21.0), (27.0, 24.5), (26.8, 29.0), (23.0, 31.8),
        (17.5, 32.0), (12.5, 29.5)],
    # left arm down, across, up to the top of the stem, then the whole stem down
    4: [(17.0, 8.0), (14.5, 16.0), (12.0, 23.5), (12.0, 23.5), (19.0, 23.5), (28.0, 23.5),
        (28.0, 23.5), (25.0, 23.5), (25.0, 23.5), (24.5, 8.0), (24.5, 8.0), (24.0, 20.0),
        (23.5, 32.0)],
    # top bar (right to left), down, then the belly
    5: [(27.0, 8.0), (21.0, 8.0), (15.5, 8.3), (15.5, 8.3), (14.5, 19.0), (14.5, 19.0),
        (19.5, 17.3), (24.5, 18.5), (27.3, 22.5), (27.0, 27.5), (23.5, 31.5), (18.0, 32.0),
        (13.0, 29.5)],
    # down the left side from the top right, then the bottom loop
    6: [(25.0, 8.5), (20.0, 10.0), (15.5, 15.0), (13.0, 21.5), (13.3, 27.5), (17.0, 31.5),
        (22.0, 32.0), (26.0, 29.0), (26.8, 24.0), (24.0, 20.3), (19.0, 19.8), (15.0, 22.5),
        (13.5, 25.5)],
    # top bar, then a long diagonal stroke down
    7: [(12.0, 8.5), (20.0, 8.2), (28.0, 8.0), (28.0, 8.0), (24.5, 15.5), (21.5, 23.0),
        (19.0, 32.0)],
    # figure-eight: over the top to the left, across the middle, round the bottom, back up
    8: [(25.0, 11.0), (21.5, 8.0), (16.5, 8.8), (14.5, 13.0), (17.0, 17.3), (20.0, 19.5),
        (23.5, 22.0), (26.3, 26.0), (24.5, 30.8), (20.0, 32.0), (15.0, 30.5), (13.8, 26.0),
        (16.5, 22.0), (20.0, 19.5), (23.5, 16.5), (25.5, 13.0), (23.5, 9.0)],
    # loop drawn counter-clockwise from its right side, then the tail straight down
    9: [(26.0, 11.0), (22.5, 8.3), (17.5, 8.5), (14.0, 11.5), (13.5, 16.0), (16.5, 19.5),
        (21.5, 19.5), (25.0, 16.5), (26.5, 10.5), (26.5, 10.5), (26.0, 21.0), (25.0, 32.0)],
}


def _frozen(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


DIGIT_TEMPLATES: dict[int, np.ndarray] = {
    label: _frozen(np.asarray(points, dtype=np.float64))
    for label, points in _RAW_TEMPLATES.items()
}
"""Key points ``(K_d, 2)`` of every digit in the 40x40 px frame, ``(x, y)`` with y down.

Two consecutive equal rows mark a sharp corner (the curve is split there).  Read-only.
"""


@dataclass(frozen=True)
class _Template:
    """A template split into its distinct key points and the smooth pieces between corners."""

    points: np.ndarray  # (U, 2) distinct consecutive key points
    pieces: tuple[tuple[int, int], ...]  # [first, last] indices into ``points``, inclusive


def _split_template(key_points: np.ndarray) -> _Template:
    key_points = np.asarray(key_points, dtype=np.float64)
    if key_points.ndim != 2 or key_points.shape[1] != 2 or len(key_points) < 2:
        raise ValueError(f"key points must be (K >= 2, 2), got {key_points.shape}")
    repeated = np.all(key_points[1:] == key_points[:-1], axis=1)
    points = key_points[np.concatenate([[True], ~repeated])]
    # index in ``points`` of each corner (a key point followed by its repeat)
    corners = np.cumsum(~repeated)[repeated]
    bounds = [0, *corners.tolist(), len(points) - 1]
    pieces = tuple((a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a)
    if not pieces:
        raise ValueError("key points must contain at least two distinct points")
    return _Template(points=points, pieces=pieces)


_TEMPLATES = {label: _split_template(points) for label, points in DIGIT_TEMPLATES.items()}


def _catmull_rom(points: np.ndarray, samples_per_segment: int) -> np.ndarray:
    """Dense centripetal Catmull-Rom curve through ``points`` (n, 2), both ends included."""
    n = len(points)
    if n == 2:
        u = np.linspace(0.0, 1.0, samples_per_segment + 1)[:, None]
        return points[0] + u * (points[1] - points[0])
    # phantom end points by reflection: the end tangents point at the neighbouring key point
    ext = np.concatenate([2 * points[:1] - points[1:2], points, 2 * points[-1:] - points[-2:-1]])
    p0, p1, p2, p3 = ext[:-3], ext[1:-2], ext[2:-1], ext[3:]  # (n - 1, 2) each
    eps = 1e-9
    t1 = np.sqrt(np.linalg.norm(p1 - p0, axis=1)) + eps
    t2 = t1 + np.sqrt(np.linalg.norm(p2 - p1, axis=1)) + eps
    t3 = t2 + np.sqrt(np.linalg.norm(p3 - p2, axis=1)) + eps
    t1, t2, t3 = t1[:, None, None], t2[:, None, None], t3[:, None, None]
    u = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[None, :, None]
    t = t1 + u * (t2 - t1)  # (n - 1, m, 1); t0 = 0
    p0, p1, p2, p3 = p0[:, None], p1[:, None], p2[:, None], p3[:, None]
    # Barry-Goldman pyramid
    a1 = ((t1 - t) * p0 + t * p1) / t1
    a2 = ((t2 - t) * p1 + (t - t1) * p2) / (t2 - t1)
    a3 = ((t3 - t) * p2 + (t - t2) * p3) / (t3 - t2)
    b1 = ((t2 - t) * a1 + t * a2) / t2
    b2 = ((t3 - t) * a2 + (t - t1) * a3) / (t3 - t1)
    c = ((t2 - t) * b1 + (t - t1) * b2) / (t2 - t1)
    return np.concatenate([c.reshape(-1, 2), points[-1:]])


def min_jerk(n_points: int = N_POINTS) -> np.ndarray:
    """Minimum-jerk profile ``s(t) = 10 t^3 - 15 t^4 + 6 t^5`` at ``t = linspace(0, 1, n)``.

    Args:
        n_points: number of samples (``T + 1``).

    Returns:
        ``(n_points,)`` float64, rising from 0 to 1 with zero velocity and acceleration at both
        ends.
    """
    t = np.linspace(0.0, 1.0, n_points)
    return t**3 * (10.0 + t * (-15.0 + 6.0 * t))


_MIN_JERK = _frozen(min_jerk(N_POINTS))


def _dense_curve(template: _Template, points: np.ndarray) -> np.ndarray:
    chunks = []
    for k, (first, last) in enumerate(template.pieces):
        piece = _catmull_rom(points[first : last + 1], _SAMPLES_PER_SEGMENT)
        chunks.append(piece if k == 0 else piece[1:])  # corner points shared by two pieces
    return np.concatenate(chunks)


def _arc_length_resample(dense: np.ndarray, profile: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    keep = np.concatenate([[True], steps > 1e-12])
    dense = dense[keep]
    arc = np.concatenate([[0.0], np.cumsum(steps[keep[1:]])])
    target = profile * arc[-1]
    return np.stack([np.interp(target, arc, dense[:, 0]), np.interp(target, arc, dense[:, 1])],
                    axis=1)


def smooth_path(key_points: np.ndarray, n_points: int = N_POINTS) -> np.ndarray:
    """Smooth minimum-jerk pen path through key points, without any randomness.

    Args:
        key_points: ``(K, 2)`` key points (x, y) in px; two consecutive equal rows mark a sharp
            corner.
        n_points: number of trajectory samples (``T + 1``).

    Returns:
        ``(n_points, 2)`` float64: the centripetal Catmull-Rom curve through the key points,
        sampled by arc length with the minimum-jerk profile (first point = first key point,
        last point = last key point).
    """
    template = _split_template(key_points)
    return _arc_length_resample(_dense_curve(template, template.points), min_jerk(n_points))


def _check_label(label: int) -> int:
    label = int(label)
    if label not in _TEMPLATES:
        raise ValueError(f"label must be a digit 0..9, got {label}")
    return label


def _signed_range(u: float, low: float, high: float) -> float:
    """``u`` in ``[-1, 1]`` -> a value of magnitude in ``[low, high]`` with the sign of ``u``.

    For ``low = 0`` this is ``u * high`` exactly, the plain symmetric range.
    """
    return float(np.sign(u) * (low + abs(u) * (high - low))) if low else float(u * high)


def pen_path(label: int, rng: np.random.Generator, style: DigitStyle = DigitStyle()) -> np.ndarray:
    """Random pen trajectory of one digit: key-point jitter, one affine transform, min-jerk.

    The random numbers are always drawn in the same order and number (jitter, then rotation,
    scale, shear, x and y translation), whatever the style, so styles change a sample
    smoothly.

    Args:
        label: the digit, 0..9.
        rng: source of randomness.
        style: the randomisation knobs.

    Returns:
        ``(301, 2)`` float64 trajectory ``y`` in px of the 40x40 frame (x = column, y = row),
        inside ``[0, 39]``.
    """
    template = _TEMPLATES[_check_label(label)]
    jitter = np.clip(rng.standard_normal(template.points.shape), -_JITTER_CLIP, _JITTER_CLIP)
    rot, scale, shear, tx, ty = rng.uniform(-1.0, 1.0, size=5)
    angle = np.deg2rad(_signed_range(rot, style.min_rotation_deg, style.max_rotation_deg))
    cos, sin = np.cos(angle), np.sin(angle)
    rotation = np.array([[cos, -sin], [sin, cos]])
    shear_matrix = np.array([[1.0, shear * style.max_shear], [0.0, 1.0]])
    matrix = (1.0 + _signed_range(scale, style.min_scale, style.max_scale)) * \
        (rotation @ shear_matrix)
    offset = _CENTRE + style.max_translation_px * np.array([tx, ty])
    points = template.points + style.jitter_px * jitter
    points = (points - _CENTRE) @ matrix.T + offset
    path = _arc_length_resample(_dense_curve(template, points), _MIN_JERK)
    return np.clip(path, 0.0, IMAGE_SIZE - 1.0)


def render(trajectory: np.ndarray, style: DigitStyle = DigitStyle()) -> np.ndarray:
    """Render a pen path as an anti-aliased stroke of width ``style.stroke_width_px``.

    The ink is the set of points closer than half the stroke width to the polyline through
    the trajectory (round ends), rasterised on a 5x supersampled canvas, area-averaged down to
    40x40 and blurred with ``style.blur_sigma_px``.

    Args:
        trajectory: ``(N, 2)`` points (x = column, y = row) in px of the 40x40 frame; pixel
            ``(r, c)`` has its centre at ``(x=c, y=r)``.
        style: uses ``stroke_width_px`` and ``blur_sigma_px``.

    Returns:
        ``(40, 40)`` uint8 image, 0 background, 255 ink.
    """
    trajectory = np.asarray(trajectory, dtype=np.float64)
    if trajectory.ndim != 2 or trajectory.shape[1] != 2 or len(trajectory) == 0:
        raise ValueError(f"trajectory must be (N >= 1, 2), got {trajectory.shape}")
    s = _SUPERSAMPLE
    # low-res pixel c spans [c - 0.5, c + 0.5] = supersampled pixel centres c*s .. c*s + s - 1
    fixed = np.rint(((trajectory + 0.5) * s - 0.5) * (1 << _SHIFT_BITS)).astype(np.int32)
    if len(fixed) == 1:  # a single point is drawn as a dot
        fixed = np.repeat(fixed, 2, axis=0)
    # a 1-px centre line (zeros) on the supersampled canvas, then the exact Euclidean distance
    # of every supersampled pixel to it: ink where the distance is below half the stroke width
    canvas = np.full((IMAGE_SIZE * s, IMAGE_SIZE * s), 255, dtype=np.uint8)
    cv2.polylines(canvas, [fixed.reshape(-1, 1, 2)], isClosed=False, color=0, thickness=1,
                  lineType=cv2.LINE_8, shift=_SHIFT_BITS)
    distance = cv2.distanceTransform(canvas, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    coverage = np.clip(0.5 * style.stroke_width_px * s + 0.5 - distance, 0.0, 1.0)
    image = 255.0 * cv2.resize(coverage, (IMAGE_SIZE, IMAGE_SIZE), interpolation=cv2.INTER_AREA)
    if style.blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), sigmaX=style.blur_sigma_px,
                                 sigmaY=style.blur_sigma_px, borderType=cv2.BORDER_CONSTANT)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def synthesise_one(label: int, seed: int, index: int,
                   style: DigitStyle = DigitStyle()) -> tuple[np.ndarray, np.ndarray]:
    """One sample, a pure function of ``(label, seed, index, style)``.

    Args:
        label: the digit, 0..9.
        seed: dataset seed (non-negative).
        index: sample index (non-negative); the generator is
            ``np.random.default_rng([seed, index])``.
        style: the randomisation and rendering knobs.

    Returns:
        ``(image, trajectory)``: ``(40, 40)`` uint8 and ``(301, 2)`` float32 in px.
    """
    rng = np.random.default_rng([seed, index])
    path = pen_path(label, rng, style)
    image = render(path, style)
    if style.noise_std > 0:  # drawn after the path: the trajectory is that of the clean style
        noisy = image + rng.normal(0.0, style.noise_std, image.shape)
        image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return image, path.astype(np.float32)


def synthesise(num: int, seed: int = 0, style: DigitStyle = DigitStyle(),
               start: int = 0) -> dict[str, np.ndarray]:
    """Samples ``start .. start + num - 1``; sample ``i`` is digit ``i % 10`` (balanced classes).

    Args:
        num: number of samples.
        seed: dataset seed (non-negative).
        style: the randomisation and rendering knobs.
        start: index of the first sample, so a dataset can be made in independent chunks.

    Returns:
        ``{"image": (num, 40, 40) uint8, "trajectory": (num, 301, 2) float32,
        "label": (num,) int64}``.
    """
    if num < 0 or start < 0:
        raise ValueError(f"num and start must be non-negative, got num={num}, start={start}")
    images = np.empty((num, IMAGE_SIZE, IMAGE_SIZE), dtype=np.uint8)
    trajectories = np.empty((num, N_POINTS, 2), dtype=np.float32)
    labels = np.arange(start, start + num, dtype=np.int64) % 10
    for k in range(num):
        images[k], trajectories[k] = synthesise_one(int(labels[k]), seed, start + k, style)
    return {"image": images, "trajectory": trajectories, "label": labels}
