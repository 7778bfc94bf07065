import dataclasses

import numpy as np
import pytest

from ndp_il.data.digits import (
    DIGIT_TEMPLATES,
    IMAGE_SIZE,
    N_POINTS,
    DigitStyle,
    min_jerk,
    pen_path,
    render,
    smooth_path,
    synthesise,
    synthesise_one,
)

STILL = DigitStyle(jitter_px=0.0, max_rotation_deg=0.0, max_translation_px=0.0, max_scale=0.0,
                   max_shear=0.0)


@pytest.fixture(scope="module")
def data():
    return synthesise(300, seed=3)


def bilinear(image, points):
    """Image intensity at (x, y) points (x = column, y = row)."""
    img = image.astype(np.float64)
    x, y = points[:, 0], points[:, 1]
    c0 = np.clip(np.floor(x).astype(int), 0, IMAGE_SIZE - 2)
    r0 = np.clip(np.floor(y).astype(int), 0, IMAGE_SIZE - 2)
    fx, fy = x - c0, y - r0
    return ((1 - fy) * ((1 - fx) * img[r0, c0] + fx * img[r0, c0 + 1])
            + fy * ((1 - fx) * img[r0 + 1, c0] + fx * img[r0 + 1, c0 + 1]))


def fit_affine(src, dst):
    """Least-squares dst ~ src @ M.T + b; returns M (2, 2), b (2,), max residual."""
    a = np.c_[src, np.ones(len(src))]
    coef, *_ = np.linalg.lstsq(a, dst, rcond=None)
    return coef[:2].T, coef[2], np.abs(a @ coef - dst).max()


# --- shapes, labels, determinism -------------------------------------------------------------

def test_constants_and_style_defaults():
    assert N_POINTS == 301 and IMAGE_SIZE == 40
    style = DigitStyle()
    assert dataclasses.astuple(style) == (0.6, 8.0, 3.0, 0.10, 0.10, 2.6, 0.6, 0.0, 0.0, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        style.jitter_px = 1.0


def test_synthesise_shapes_dtypes_and_balanced_labels(data):
    assert data["image"].shape == (300, 40, 40) and data["image"].dtype == np.uint8
    assert data["trajectory"].shape == (300, 301, 2) and data["trajectory"].dtype == np.float32
    assert data["label"].shape == (300,) and data["label"].dtype == np.int64
    np.testing.assert_array_equal(data["label"], np.arange(300) % 10)
    np.testing.assert_array_equal(np.bincount(data["label"], minlength=10), np.full(10, 30))
    assert np.isfinite(data["trajectory"]).all()


def test_synthesise_empty():
    out = synthesise(0)
    assert out["image"].shape == (0, 40, 40) and out["trajectory"].shape == (0, 301, 2)
    assert out["label"].shape == (0,)


def test_deterministic_and_independent_of_batching():
    a = synthesise(12, seed=5)
    b = synthesise(12, seed=5)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    chunk = synthesise(5, seed=5, start=7)
    np.testing.assert_array_equal(chunk["label"], np.arange(7, 12) % 10)
    for key in a:
        np.testing.assert_array_equal(chunk[key], a[key][7:12])
    image, traj = synthesise_one(3, seed=5, index=3)
    np.testing.assert_array_equal(image, a["image"][3])
    np.testing.assert_array_equal(traj, a["trajectory"][3])
    assert image.dtype == np.uint8 and traj.dtype == np.float32


def test_different_seeds_and_indices_differ():
    a = synthesise(10, seed=0)
    b = synthesise(10, seed=1)
    for i in range(10):
        assert not np.array_equal(a["trajectory"][i], b["trajectory"][i])
        assert not np.array_equal(a["image"][i], b["image"][i])
    _, t0 = synthesise_one(4, 0, 4)
    _, t1 = synthesise_one(4, 0, 14)
    assert not np.array_equal(t0, t1)


def test_invalid_label_raises():
    with pytest.raises(ValueError):
        pen_path(10, np.random.default_rng(0))
    with pytest.raises(ValueError):
        synthesise(-1)


# --- templates and trajectories --------------------------------------------------------------

def test_templates_cover_all_digits_inside_the_central_area():
    assert sorted(DIGIT_TEMPLATES) == list(range(10))
    for label, keys in DIGIT_TEMPLATES.items():
        assert keys.ndim == 2 and keys.shape[1] == 2 and len(keys) >= 4, label
        assert keys.min() >= 7.5 and keys.max() <= 32.5, label
        assert not keys.flags.writeable
        path = smooth_path(keys)
        assert path.min() >= 7.0 and path.max() <= 33.0, label


def test_trajectories_stay_in_frame(data):
    traj = data["trajectory"]
    assert traj.min() >= 0.0 and traj.max() <= IMAGE_SIZE - 1
    # the templates leave a margin: no sample comes near the border
    assert traj.min() > 1.0 and traj.max() < IMAGE_SIZE - 2.0


def test_worst_case_style_stays_in_frame():
    style = DigitStyle(jitter_px=1.0)
    for index in range(100):
        _, traj = synthesise_one(index % 10, seed=11, index=index, style=style)
        assert traj.min() > 0.5 and traj.max() < IMAGE_SIZE - 1.5


def test_no_randomness_gives_the_template_smooth_path():
    rng = np.random.default_rng(0)
    for label, keys in DIGIT_TEMPLATES.items():
        path = pen_path(label, rng, STILL)
        assert path.shape == (301, 2) and path.dtype == np.float64
        np.testing.assert_allclose(path, smooth_path(keys), atol=1e-9)
        # y0 = first key point, g = last key point
        np.testing.assert_allclose(path[0], keys[0], atol=1e-9)
        np.testing.assert_allclose(path[-1], keys[-1], atol=1e-9)


def test_smooth_path_passes_through_every_key_point():
    for label, keys in DIGIT_TEMPLATES.items():
        path = smooth_path(keys, n_points=20001)
        gaps = np.linalg.norm(path[:, None] - keys[None], axis=2).min(axis=0)
        assert gaps.max() < 0.05, label


def test_first_point_is_y0_with_the_pen_at_rest(data):
    traj = data["trajectory"].astype(np.float64)
    steps = np.linalg.norm(np.diff(traj, axis=1), axis=2)
    # y0 = trajectory[0] is where the ink starts: the pen barely moves during the first steps
    assert steps[:, 0].max() < 1e-2 and steps[:, -1].max() < 1e-2
    for image, path in zip(data["image"][:50], traj[:50], strict=True):
        assert bilinear(image, path[:1])[0] > 150 and bilinear(image, path[-1:])[0] > 150


def test_min_jerk_profile():
    s = min_jerk(301)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0)
    assert np.all(np.diff(s) > 0)
    t = np.linspace(0, 1, 301)
    np.testing.assert_allclose(s, 10 * t**3 - 15 * t**4 + 6 * t**5, atol=1e-12)


def test_speed_follows_minimum_jerk(data):
    traj = data["trajectory"].astype(np.float64)
    steps = np.linalg.norm(np.diff(traj, axis=1), axis=2)  # (B, 300)
    middle = steps[:, 145:155].mean(axis=1)
    ends = np.minimum(steps[:, :10].mean(axis=1), steps[:, -10:].mean(axis=1))
    assert np.all(middle > 5 * ends)
    assert np.all(np.argmax(steps, axis=1) > 100) and np.all(np.argmax(steps, axis=1) < 200)
    # step lengths are the arc length times the increments of s(t) (chords ~ arcs)
    expected = steps.sum(axis=1, keepdims=True) * np.diff(min_jerk(301))[None]
    rel = np.abs(steps - expected).sum(axis=1) / steps.sum(axis=1)
    assert np.median(rel) < 0.01 and rel.max() < 0.05  # sharp corners shorten a chord or two


def test_affine_ranges_are_respected():
    keys = {label: smooth_path(k) for label, k in DIGIT_TEMPLATES.items()}
    centre = np.array([19.5, 19.5])
    n = 60

    def samples(**maxima):
        style = dataclasses.replace(STILL, **maxima)
        for i in range(n):
            label = i % 10
            path = pen_path(label, np.random.default_rng([1, i]), style)
            yield fit_affine(keys[label] - centre, path - centre)

    angles, scales, shifts = [], [], []
    for m, b, resid in samples(max_rotation_deg=8.0):  # similarity: exact
        assert resid < 1e-6
        angles.append(np.degrees(np.arctan2(m[1, 0], m[0, 0])))
        np.testing.assert_allclose(m.T @ m, np.eye(2), atol=1e-9)
        np.testing.assert_allclose(b, 0.0, atol=1e-9)
    assert np.abs(angles).max() <= 8.0 + 1e-9 and np.abs(angles).max() > 6.0
    for m, _, resid in samples(max_scale=0.1):
        assert resid < 1e-6
        scales.append(m[0, 0])
        np.testing.assert_allclose(m, m[0, 0] * np.eye(2), atol=1e-9)
    assert min(scales) >= 0.9 - 1e-9 and max(scales) <= 1.1 + 1e-9
    assert max(scales) - min(scales) > 0.15
    for m, b, resid in samples(max_translation_px=3.0):
        assert resid < 1e-6
        np.testing.assert_allclose(m, np.eye(2), atol=1e-9)
        shifts.append(b)
    shifts = np.abs(shifts)
    assert shifts.max() <= 3.0 + 1e-9 and shifts.max(axis=0).min() > 2.5
    shears = []
    for m, _, resid in samples(max_shear=0.1):  # the spline is not shear-invariant: approximate
        assert resid < 0.5
        shears.append(m[0, 1])
    assert np.abs(shears).max() < 0.12 and np.abs(shears).max() > 0.07


def test_jitter_moves_the_path_by_about_its_std():
    style = dataclasses.replace(STILL, jitter_px=0.6)
    for label, keys in DIGIT_TEMPLATES.items():
        path = pen_path(label, np.random.default_rng([2, label]), style)
        offset = np.abs(path - smooth_path(keys))
        assert 0.05 < offset.mean() < 1.5, label
        assert offset.max() < 3 * 0.6 * 1.5, label


# --- rendering -------------------------------------------------------------------------------

def test_render_follows_the_frame_convention():
    x = np.linspace(5.0, 30.0, 301)
    horizontal = render(np.stack([x, np.full_like(x, 10.0)], axis=1))
    assert horizontal.shape == (40, 40) and horizontal.dtype == np.uint8
    rows = horizontal.astype(np.float64).sum(axis=1)
    assert np.sum(rows * np.arange(40)) / rows.sum() == pytest.approx(10.0, abs=1e-6)
    assert horizontal[10, 5:31].min() > 200 and horizontal[10, :3].max() == 0
    assert horizontal[10, 33:].max() == 0 and horizontal[:7].max() == 0
    # sub-pixel positions: the centre line is rasterised on a 5x canvas (0.1 px), and the
    # centroid of a pixelated stroke is itself off by a few hundredths; no bias on average
    y = np.linspace(8.0, 32.0, 301)
    errors = []
    for x0 in np.linspace(7.0, 8.0, 40, endpoint=False):
        vertical = render(np.stack([np.full_like(y, x0), y], axis=1))
        cols = vertical.astype(np.float64).sum(axis=0)
        errors.append(np.sum(cols * np.arange(40)) / cols.sum() - x0)
    assert np.abs(errors).max() < 0.16 and abs(np.mean(errors)) < 0.02


def test_render_stroke_width_and_blur():
    x = np.linspace(5.0, 35.0, 301)
    line = np.stack([x, 20.0 + 0.2 * (x - 20.0)], axis=1)
    length = 30.0 * np.hypot(1.0, 0.2)
    for width in (2.0, 2.6, 3.2):
        image = render(line, DigitStyle(stroke_width_px=width, blur_sigma_px=0.0))
        ink = image.sum() / 255.0 - np.pi * (width / 2) ** 2  # minus the round caps
        assert ink / length == pytest.approx(width, rel=0.08)
    sharp = render(line, DigitStyle(blur_sigma_px=0.0)).astype(np.float64)
    blurred = render(line).astype(np.float64)
    assert blurred.sum() == pytest.approx(sharp.sum(), rel=0.02)  # blur keeps the ink
    assert np.count_nonzero(blurred) > np.count_nonzero(sharp)
    assert render(np.array([[20.0, 20.0]]))[20, 20] > 100  # a single point is a dot


def test_trajectory_follows_the_ink(data):
    values = np.stack([bilinear(im, tr) for im, tr in
                       zip(data["image"], data["trajectory"].astype(np.float64), strict=True)])
    assert values.mean() > 220
    assert np.percentile(values, 1) > 170
    # and the ink is near the trajectory: no ink further than 3 px from the pen path
    for image, traj in zip(data["image"][:20], data["trajectory"][:20], strict=True):
        rows, cols = np.nonzero(image > 20)
        pts = np.stack([cols, rows], axis=1).astype(np.float64)
        dist = np.linalg.norm(pts[:, None] - traj[None], axis=2).min(axis=1)
        assert dist.max() < 3.0


def test_images_look_like_strokes(data):
    images = data["image"].astype(np.float64)
    assert images.max() == 255
    ink_fraction = (images > 127).mean(axis=(1, 2))
    assert ink_fraction.min() > 0.04 and ink_fraction.max() < 0.25
    # a 2.6 px stroke: ink mass over path length is about the stroke width
    traj = data["trajectory"].astype(np.float64)
    length = np.linalg.norm(np.diff(traj, axis=1), axis=2).sum(axis=1)
    width = images.sum(axis=(1, 2)) / 255.0 / length
    assert 2.2 < width.mean() < 3.0
    # the digits are centred: little ink on the outer 3 px (only the largest, most shifted
    # samples reach it vertically), none in the outer columns
    inner = images[:, 3:-3, 3:-3].sum(axis=(1, 2)) / images.sum(axis=(1, 2))
    assert inner.min() > 0.85 and inner.mean() > 0.995
    assert images[:, :, :3].max() == 0 and images[:, :, -3:].max() == 0


def test_classes_differ_and_vary_within(data):
    images = data["image"].astype(np.float64)
    labels = data["label"]
    means = np.stack([images[labels == k].mean(axis=0) for k in range(10)])
    between = np.linalg.norm(means[:, None] - means[None], axis=(2, 3))
    off_diagonal = between[~np.eye(10, dtype=bool)]
    assert off_diagonal.min() > 600  # RMS > 15 grey levels per pixel between any two classes
    for k in range(10):
        within = np.linalg.norm(images[labels == k] - means[k], axis=(1, 2))
        assert within.min() > 300, k  # no sample is the class mean: real variation
        pairwise = np.linalg.norm(images[labels == k][:, None] - images[labels == k][None],
                                  axis=(2, 3))
        assert pairwise[~np.eye(len(pairwise), dtype=bool)].min() > 0, k
    # nearest class mean (fitted on another seed) recognises most fresh samples
    fresh = synthesise(200, seed=4)
    dist = np.linalg.norm(fresh["image"].astype(np.float64)[:, None] - means[None], axis=(2, 3))
    assert (dist.argmin(axis=1) == fresh["label"]).mean() > 0.7


# ----------------------------------------------------------- shifted styles (generalisation)
def test_signed_range_keeps_the_sign_and_the_plain_range_is_unchanged():
    from ndp_il.data.digits import _signed_range

    u = np.linspace(-1, 1, 41)
    assert [_signed_range(x, 0.0, 8.0) for x in u] == [float(x * 8.0) for x in u]
    shifted = np.array([_signed_range(x, 8.0, 20.0) for x in u if x != 0])
    assert np.all(np.abs(shifted) >= 8.0) and np.all(np.abs(shifted) <= 20.0)
    assert np.array_equal(np.sign(shifted), np.sign(u[u != 0]))


def test_a_shifted_rotation_turns_the_digit_further_than_training_ever_does():
    def angle_of(style, index):
        path = synthesise_one(1, 3, index, style)[1].astype(np.float64)
        d = path[-1] - path[0]  # a "1" is one stroke: its direction shows the rotation
        return np.degrees(np.arctan2(d[0], d[1]))

    plain = DigitStyle(jitter_px=0.0, max_shear=0.0)
    upright = angle_of(DigitStyle(jitter_px=0.0, max_shear=0.0, max_rotation_deg=0.0), 0)
    turned = DigitStyle(jitter_px=0.0, max_shear=0.0, min_rotation_deg=15.0,
                        max_rotation_deg=20.0)
    for index in range(10):
        assert abs(angle_of(plain, index) - upright) <= 8.0 + 1e-6
        assert 15.0 - 1e-6 <= abs(angle_of(turned, index) - upright) <= 20.0 + 1e-6


def test_image_noise_changes_the_image_but_not_the_trajectory():
    clean_image, clean_path = synthesise_one(4, 0, 5, DigitStyle())
    noisy_image, noisy_path = synthesise_one(4, 0, 5, DigitStyle(noise_std=20.0))
    np.testing.assert_array_equal(clean_path, noisy_path)
    difference = noisy_image.astype(float) - clean_image
    assert 10.0 < difference.std() < 20.0  # clipped at 0 / 255, so below the std asked for


def test_bad_styles_are_refused():
    with pytest.raises(ValueError, match="min <= max"):
        DigitStyle(min_rotation_deg=10.0, max_rotation_deg=5.0)
    with pytest.raises(ValueError, match="finite number >= 0"):
        DigitStyle(noise_std=-1.0)
