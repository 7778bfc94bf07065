import mujoco
import numpy as np
import pytest

from ndp_il.envs.tracer import (
    PX_TO_M,
    TORQUE_LIMITS_NM,
    WORKSPACE_PX,
    PenTracer,
    TracerConfig,
    elbow_range_deg,
    estimate_lag_s,
    forward_kinematics,
    inverse_kinematics,
    px_to_world,
    traced_error_px2,
    world_to_px,
)

SMOOTH_TOL_PX2 = 0.2  # measured: line 0.013, circle 0.054 px^2 with the default gains


def min_jerk(n=301):
    s = np.linspace(0.0, 1.0, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def line(n=301):
    s = min_jerk(n)
    return np.stack([8 + 24 * s, 10 + 20 * s], -1)


def circle(n=301):
    a = 2 * np.pi * min_jerk(n)
    return np.stack([20 + 10 * np.cos(a), 20 + 10 * np.sin(a)], -1)


@pytest.fixture(scope="module")
def tracer():
    return PenTracer()


def test_mapping_flips_y_and_uses_5mm_pixels():
    assert PX_TO_M == 0.005
    np.testing.assert_allclose(px_to_world([20.0, 20.0]), [0.0, 0.30])
    np.testing.assert_allclose(px_to_world([30.0, 20.0]), [0.05, 0.30])
    np.testing.assert_allclose(px_to_world([20.0, 30.0]), [0.0, 0.25])  # row down -> towards base
    p = np.random.default_rng(0).uniform(-5, 45, size=(7, 3, 2))
    np.testing.assert_allclose(world_to_px(px_to_world(p)), p, atol=1e-12)


def test_fk_ik_round_trip_over_workspace():
    g = np.linspace(*WORKSPACE_PX, 41)
    px = np.stack(np.meshgrid(g, g), -1)
    pts = px_to_world(px)
    q = inverse_kinematics(pts)
    assert q.shape == pts.shape
    np.testing.assert_allclose(forward_kinematics(q), pts, atol=1e-12)
    assert np.all(q[..., 1] > 0)  # the fixed elbow branch


def test_workspace_is_away_from_singularities():
    low, high = elbow_range_deg()
    assert 30 < low < high < 150


def test_model_pen_site_matches_forward_kinematics(tracer):
    m, d = tracer.model, mujoco.MjData(tracer.model)
    for q in np.random.default_rng(1).uniform([-1.0, 0.3], [2.5, 2.7], size=(20, 2)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site("pen_tip").xpos[:2], forward_kinematics(q), atol=1e-12)


@pytest.mark.parametrize("curve", [line, circle])
def test_smooth_curves_are_traced_closely_with_a_small_lag(tracer, curve):
    y = curve()
    r = tracer.trace(y)
    assert r.traced_px.shape == r.commanded_px.shape == r.joint_targets.shape == (301, 2)
    assert r.error_px2 < SMOOTH_TOL_PX2
    assert r.error_px2 == pytest.approx(traced_error_px2(r.traced_px, y))
    assert 0.005 < r.lag_s < 0.03  # ~kv/kp = 15 ms
    assert r.clipped == 0
    assert np.all(r.peak_torque_nm < np.array(TORQUE_LIMITS_NM) / 4)
    np.testing.assert_allclose(r.times_s[[0, -1]], [0.0, 3.0])


def test_traced_path_starts_at_first_point(tracer):
    r = tracer.trace(circle())
    np.testing.assert_allclose(r.traced_px[0], circle()[0], atol=1e-9)


def test_abrupt_jump_costs_more_than_a_smooth_path(tracer):
    smooth = line()
    jump = smooth.copy()
    jump[150:] += 8.0
    r_smooth, r_jump = tracer.trace(smooth), tracer.trace(jump)
    assert r_jump.error_px2 > 5 * r_smooth.error_px2
    assert r_jump.error_px2 > 0.2
    np.testing.assert_allclose(r_jump.peak_torque_nm, TORQUE_LIMITS_NM)  # servos saturate


def test_deterministic(tracer):
    y = circle()
    a, b = tracer.trace(y), tracer.trace(y)
    c = PenTracer().trace(y)
    for r in (b, c):
        assert np.array_equal(a.traced_px, r.traced_px)
        assert a.lag_s == r.lag_s and a.error_px2 == r.error_px2


def test_batch_equals_single_traces(tracer):
    ys = np.stack([line(), circle(), line()[::-1]])
    batch = tracer.trace_batch(ys, chunk_size=2)
    assert len(batch) == 3
    for y, rb in zip(ys, batch, strict=True):
        assert np.array_equal(rb.traced_px, tracer.trace(y).traced_px)


def test_rollout_matches_a_plain_step_loop(tracer):
    y = circle(31)
    r = tracer.trace(y)
    m, d = tracer.model, mujoco.MjData(tracer.model)
    n_sub = round(3.0 / 30 / tracer.config.timestep_s)
    n_settle = round(tracer.config.settle_s / tracer.config.timestep_s)
    q = r.joint_targets
    d.qpos[:] = q[0]
    d.ctrl[:] = q[0]
    for _ in range(n_settle):
        mujoco.mj_step(m, d)
    traced = [forward_kinematics(d.qpos.copy())]
    for i in range(1, len(q)):
        for j in range(1, n_sub + 1):
            d.ctrl[:] = q[i - 1] + (q[i] - q[i - 1]) * j / n_sub
            mujoco.mj_step(m, d)
        traced.append(forward_kinematics(d.qpos.copy()))
    np.testing.assert_allclose(r.traced_px, world_to_px(np.array(traced)), atol=1e-9)


def test_nan_raises(tracer):
    y = line()
    y[17, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        tracer.trace(y)
    with pytest.raises(ValueError, match="NaN"):
        tracer.trace_batch(np.stack([line(), y]))


def test_bad_shapes_raise(tracer):
    with pytest.raises(ValueError, match="shape"):
        tracer.trace(np.zeros((301, 3)))
    with pytest.raises(ValueError, match="shape"):
        tracer.trace(np.zeros((1, 2)))


def test_out_of_workspace_points_are_clipped_and_counted(tracer):
    y = circle()
    y[100:120, 0] = 80.0
    y[200, :] = [-1e6, 1e6]
    r = tracer.trace(y)
    assert r.clipped == 21
    low, high = WORKSPACE_PX
    assert r.target_px.min() >= low and r.target_px.max() <= high
    assert np.all(np.isfinite(r.traced_px))
    # a saturated 50 px jump overshoots by ~2.5 px (measured), nothing runs away
    assert r.traced_px.min() > low - 5 and r.traced_px.max() < high + 5
    assert r.error_px2 > 10  # measured against what was asked
    wild = np.random.default_rng(2).uniform(-100, 140, size=(301, 2))
    assert np.all(np.isfinite(tracer.trace(wild).traced_px))


def test_zero_order_hold_option_and_other_lengths(tracer):
    y = circle()
    zoh = PenTracer(TracerConfig(interpolate=False)).trace(y)
    assert zoh.error_px2 < SMOOTH_TOL_PX2
    assert zoh.lag_s < tracer.trace(y).lag_s  # half a command period less
    short = tracer.trace(circle(101))  # 30 ms command period
    assert short.traced_px.shape == (101, 2) and short.error_px2 < SMOOTH_TOL_PX2


def test_config_validation():
    with pytest.raises(ValueError, match="kp"):
        TracerConfig(kp=0.0)
    with pytest.raises(ValueError, match="command period"):
        PenTracer(TracerConfig(timestep_s=0.02)).trace(circle())


def test_lag_estimate_recovers_a_known_shift():
    times = np.linspace(0.0, 3.0, 301)
    f = lambda t: np.stack([np.sin(2 * t), np.cos(3 * t)], -1)  # noqa: E731
    lag = estimate_lag_s(f(times - 0.0237), f(times), times)
    assert lag == pytest.approx(0.0237, abs=3e-4)
    assert estimate_lag_s(np.ones((301, 2)), np.ones((301, 2)), times) == 0.0


def test_error_metric():
    ref = np.zeros((301, 2))
    assert traced_error_px2(ref + [1.0, 2.0], ref) == pytest.approx(2.5)
    batch = traced_error_px2(np.stack([ref, ref + 1.0]), np.stack([ref, ref]))
    np.testing.assert_allclose(batch, [0.0, 1.0])
    with pytest.raises(ValueError):
        traced_error_px2(ref, ref[:-1])


# ------------------------------------------------------------------ realistic robot limits
def test_realistic_limits_are_met_smoothly_and_saturate_on_jitter():
    from ndp_il.envs.tracer import ROBOT_LIMITS_NM

    limited = PenTracer(TracerConfig(torque_limits_nm=ROBOT_LIMITS_NM))
    smooth = limited.trace(line())
    assert smooth.saturated_fraction == 0.0  # a min-jerk stroke stays inside the limits
    assert np.all(smooth.peak_torque_nm <= np.array(ROBOT_LIMITS_NM) * (1 + 1e-9))
    rng = np.random.default_rng(0)
    jitter = line() + rng.normal(0, 0.5, (301, 2))  # point-to-point noise, as a regression
    rough = limited.trace(jitter)
    assert 0.05 < rough.saturated_fraction <= 1.0
    np.testing.assert_allclose(rough.peak_torque_nm, ROBOT_LIMITS_NM)
    # the generous default servos follow the same jitter without saturating as often
    assert PenTracer().trace(jitter).saturated_fraction < rough.saturated_fraction


def test_bad_torque_limits_are_refused():
    with pytest.raises(ValueError, match="two positive torques"):
        TracerConfig(torque_limits_nm=(1.0, 0.0))
