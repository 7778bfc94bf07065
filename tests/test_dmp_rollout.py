import pytest
import torch
from conftest import random_dmp_inputs

from ndp_il.dmp import (
    KERNELS,
    fast_rollout,
    phase,
    reference_rollout,
    rollout,
    rollout_states,
    step_rollout,
)


def relative_error(a, b):
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-30)).item()


@pytest.mark.slow
@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("b,d,n,t",
                         [(5, 2, 30, 300), (3, 7, 10, 50), (2, 1, 1, 7), (4, 3, 64, 120)])
def test_fast_equals_reference_float64(kernel, b, d, n, t):
    w, g, y0, dy0 = random_dmp_inputs(b, d, n)
    ref = reference_rollout(w, g, y0, dy0, n_steps=t, kernel=kernel)
    fast = fast_rollout(w, g, y0, dy0, n_steps=t, kernel=kernel, states=True)
    for name, a, r in zip(("y", "dy", "ddy"), fast, ref, strict=True):
        assert a.shape == (b, t + 1, d)
        assert relative_error(a, r) < 1e-9, name


@pytest.mark.parametrize("kernel", KERNELS)
def test_fast_equals_reference_float32(kernel):
    w, g, y0, dy0 = random_dmp_inputs(16, 2, 30, dtype=torch.float32)
    ref = reference_rollout(w.double(), g.double(), y0.double(), dy0.double(), kernel=kernel)
    fast = rollout(w, g, y0, dy0, kernel=kernel, method="fast")
    loop32 = rollout(w, g, y0, dy0, kernel=kernel, method="reference")
    assert fast.dtype == torch.float32
    assert relative_error(fast.double(), ref.y) < 1e-4
    assert relative_error(loop32.double(), ref.y) < 1e-4


def test_non_default_constants_agree():
    w, g, y0, dy0 = random_dmp_inputs(3, 2, 8)
    kw = dict(n_steps=80, alpha_z=12.0, alpha_x=2.0, tau=0.7)
    assert relative_error(rollout(w, g, y0, dy0, method="fast", **kw),
                          rollout(w, g, y0, dy0, method="reference", **kw)) < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("method", ["reference", "fast"])
def test_gradcheck(method):
    w, g, y0, dy0 = (t.requires_grad_(True) for t in random_dmp_inputs(2, 2, 5, weight_scale=3))

    def fn(w, g, y0, dy0):
        return rollout_states(w, g, y0, dy0, n_steps=20, method=method)

    assert torch.autograd.gradcheck(fn, (w, g, y0, dy0))


@pytest.mark.slow
def test_gradcheck_through_learned_alpha():
    w, g, y0, dy0 = (t.requires_grad_(True) for t in random_dmp_inputs(2, 2, 5, weight_scale=3))
    alpha = torch.tensor([[20.0], [10.0]], dtype=torch.float64, requires_grad=True)

    def fn(w, g, alpha):
        return rollout(w, g, y0, dy0, n_steps=20, alpha_z=alpha)

    assert torch.autograd.gradcheck(fn, (w, g, alpha))


def test_learned_alpha_picks_the_loop_and_fast_refuses_it():
    w, g, y0, dy0 = random_dmp_inputs(2, 2, 5)
    alpha = torch.full((2, 2), 25.0, dtype=torch.float64)
    assert torch.allclose(rollout(w, g, y0, dy0, alpha_z=alpha), rollout(w, g, y0, dy0))
    with pytest.raises(ValueError, match="constant alpha_z"):
        rollout(w, g, y0, dy0, alpha_z=alpha, method="fast")


def test_first_state_is_y0_and_velocity_starts_at_dy0():
    w, g, y0, dy0 = random_dmp_inputs(4, 3, 10)
    for method in ("reference", "fast"):
        traj = rollout_states(w, g, y0, dy0, method=method)
        assert torch.equal(traj.y[:, 0], y0)
        assert torch.allclose(traj.dy[:, 0], dy0)
        assert torch.all(traj.ddy[:, 0] == 0)
        # Euler consistency: y_t = y_{t-1} + dy_{t-1} dt, dy_t = dy_{t-1} + ddy_t dt
        dt = 1.0 / 300
        assert torch.allclose(traj.y[:, 1:], traj.y[:, :-1] + traj.dy[:, :-1] * dt)
        assert torch.allclose(traj.dy[:, 1:], traj.dy[:, :-1] + traj.ddy[:, 1:] * dt)


def test_phase_matches_closed_form():
    x = phase(300)
    assert torch.allclose(x, (1 - 1 / 300) ** torch.arange(301, dtype=torch.float64))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["reference", "fast"])
def test_zero_weights_converge_to_goal(method):
    _, g, y0, dy0 = random_dmp_inputs(6, 2, 1)
    w = torch.zeros(6, 2, 10, dtype=torch.float64)
    y = rollout(w, g, y0, dy0, n_steps=3000, alpha_z=50.0, method=method)
    assert torch.allclose(y[:, -1], g, atol=1e-6)


def test_reference_loop_is_linear_in_the_features():
    """The premise of the fast path: superposing features superposes trajectories."""
    wa, ga, y0a, dy0a = random_dmp_inputs(2, 2, 6)
    wb, gb, y0b, dy0b = random_dmp_inputs(2, 2, 6, seed=1)
    v = (ga - y0a)[..., None] * wa + (gb - y0b)[..., None] * wb
    g, y0, dy0 = ga + gb, y0a + y0b, dy0a + dy0b
    w = v / (g - y0)[..., None]
    ya = reference_rollout(wa, ga, y0a, dy0a).y
    yb = reference_rollout(wb, gb, y0b, dy0b).y
    assert relative_error(reference_rollout(w, g, y0, dy0).y, ya + yb) < 1e-10


def test_step_rollout_subsamples_the_first_segment():
    w, g, y0, dy0 = random_dmp_inputs(3, 2, 10)
    seg = step_rollout(w, g, y0, dy0, m=20, k=5)
    full = rollout_states(w, g, y0, dy0, n_steps=20)
    assert seg.y.shape == (3, 5, 2)
    assert torch.allclose(seg.y, full.y[:, [4, 8, 12, 16, 20]])
    assert torch.allclose(seg.dy, full.dy[:, [4, 8, 12, 16, 20]])
    assert torch.allclose(step_rollout(w, g, y0, dy0, m=20, k=20).y, full.y[:, 1:])
    with pytest.raises(ValueError, match="1 <= k <= m"):
        step_rollout(w, g, y0, dy0, m=5, k=6)


@pytest.mark.slow
def test_step_rollout_replanning_reaches_the_goal():
    _, g, y, dy = random_dmp_inputs(2, 2, 1)
    w = torch.zeros(2, 2, 5, dtype=torch.float64)
    for _ in range(200):
        seg = step_rollout(w, g, y, dy, m=10, k=2)
        y, dy = seg.y[:, -1], seg.dy[:, -1]
    assert torch.allclose(y, g, atol=1e-3)


@pytest.mark.parametrize("bad", ["w", "g", "dy0"])
def test_shape_errors_name_the_argument(bad):
    w, g, y0, dy0 = random_dmp_inputs(2, 2, 5)
    args = {"w": w, "g": g, "y0": y0, "dy0": dy0}
    args[bad] = args[bad][..., :1] if bad != "w" else w[0]
    with pytest.raises(ValueError, match=bad):
        rollout(args["w"], args["g"], args["y0"], args["dy0"])


def test_unknown_method_is_refused():
    w, g, y0, dy0 = random_dmp_inputs(1, 1, 3)
    with pytest.raises(ValueError, match="unknown DMP method"):
        rollout(w, g, y0, dy0, method="rk4")


def test_unscaled_forcing_fast_equals_reference_and_ignores_the_goal_offset():
    w, g, y0, dy0 = random_dmp_inputs(3, 2, 12)
    fast = rollout(w, g, y0, dy0, method="fast", scale_forcing=False)
    ref = rollout(w, g, y0, dy0, method="reference", scale_forcing=False)
    assert relative_error(fast, ref) < 1e-9
    # unscaled weights v equal the paper's weights times (g - y0)
    scaled = rollout(w / (g - y0)[..., None], g, y0, dy0)
    assert relative_error(fast, scaled) < 1e-9


def test_gradcheck_unscaled_forcing():
    w, g, y0, dy0 = (t.requires_grad_(True) for t in random_dmp_inputs(2, 2, 4, weight_scale=3))
    assert torch.autograd.gradcheck(
        lambda w, g, y0: rollout(w, g, y0, dy0, n_steps=15, method="fast", scale_forcing=False),
        (w, g, y0))


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float64])
def test_impulse_responses_hold_no_subnormal_numbers(dtype):
    from ndp_il.dmp import impulse_responses
    from ndp_il.dmp.rollout import _impulse_responses_float64, negligible_magnitude

    tiny, floor = torch.finfo(dtype).tiny, negligible_magnitude(dtype)
    raw = _impulse_responses_float64(300, 30, 25.0, 6.25, 1.0, 1.0, "gaussian").to(dtype)
    if dtype != torch.float64:  # the rounding makes them: the test must see some to mean much
        assert ((raw != 0) & (raw.abs() < tiny)).sum() > 100
    k = impulse_responses(300, 30, dtype=dtype)
    assert not ((k != 0) & (k.abs() < floor)).any()
    assert torch.equal(k[k.abs() >= floor], raw[raw.abs() >= floor])  # nothing else changed


def test_responses_first_made_in_inference_mode_still_train():
    """LeRobot acts under inference mode; the cached responses must not be inference tensors."""
    from ndp_il.dmp.rollout import fast_rollout, impulse_responses

    impulse_responses.cache_clear()
    w = torch.randn(2, 3, 4)
    g, y0 = torch.randn(2, 3), torch.randn(2, 3)
    with torch.inference_mode():
        fast_rollout(w, g, y0, n_steps=17)
    assert not impulse_responses(17, 4).is_inference()
    trained = w.clone().requires_grad_()
    fast_rollout(trained, g, y0, n_steps=17).square().sum().backward()
    assert trained.grad is not None and torch.isfinite(trained.grad).all()


@pytest.mark.parametrize("alpha_z,n_steps", [(25.0, 6), (25.0, 7), (50.0, 12), (50.0, 13),
                                              (10.0, 2), (10.0, 3)])
def test_the_euler_stability_rule_says_which_integrations_diverge(alpha_z, n_steps):
    from ndp_il.dmp.rollout import euler_factor, is_euler_stable, rollout_states

    g, y = torch.ones(1, 1, dtype=torch.float64), torch.zeros(1, 1, dtype=torch.float64)
    w, dy = torch.zeros(1, 1, 3, dtype=torch.float64), None
    # T steps chained 50 times from the state the last left off at (no forcing: w = 0)
    for _ in range(50):
        path = rollout_states(w, g, y, dy, n_steps=n_steps, alpha_z=alpha_z,
                              method="reference")
        y, dy = path.y[:, -1], path.dy[:, -1]
    error = float((y - g).abs())
    assert (error < 1e-3) == is_euler_stable(alpha_z, n_steps), error
    assert is_euler_stable(alpha_z, n_steps) == (n_steps > alpha_z / 4)
    assert euler_factor(alpha_z, n_steps) == pytest.approx(1 - alpha_z / (2 * n_steps))
