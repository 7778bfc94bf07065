import pytest
import torch
from conftest import random_dmp_inputs

from ndp_il.dmp import fit, rollout

T = 300
TIME = torch.linspace(0, 1, T + 1, dtype=torch.float64)
MIN_JERK = 10 * TIME**3 - 15 * TIME**4 + 6 * TIME**5


def rms(a, b):
    return ((a - b) ** 2).mean().sqrt().item()


def test_fit_recovers_known_parameters_when_well_conditioned():
    w, g, y0, _ = random_dmp_inputs(4, 2, 10)
    dy0 = torch.zeros_like(y0)
    y = rollout(w, g, y0, dy0)
    p = fit(y, 10)
    assert torch.allclose(p.g, g, atol=1e-9)
    assert torch.allclose(p.w, w, atol=1e-5 * w.abs().max())
    assert torch.allclose(p.y0, y0) and torch.allclose(p.dy0, dy0, atol=1e-9)


def test_fit_recovers_a_rolled_out_trajectory_with_30_basis_functions():
    w, g, y0, dy0 = random_dmp_inputs(4, 2, 30)
    y = rollout(w, g, y0, dy0)
    p = fit(y, 30)
    # 30 overlapping Gaussians are nearly collinear: the trajectory comes back, w only roughly
    assert rms(rollout(p.w, p.g, p.y0, p.dy0), y) < 1e-6 * y.abs().max()


@pytest.mark.parametrize("method,tolerance", [("trajectory", 1e-5), ("forcing", 2e-2)])
def test_fit_reproduces_a_minimum_jerk_curve(method, tolerance):
    demo = torch.stack([1 + 3 * MIN_JERK, 0.5 - 2 * MIN_JERK], -1)  # (T + 1, 2), units: m
    p = fit(demo, 30, method=method)
    assert p.w.shape == (2, 30)
    again = rollout(p.w[None], p.g[None], p.y0[None], p.dy0[None])[0]
    assert (again - demo).abs().max() < tolerance


def test_fit_reproduces_a_sine_shaped_curve():
    # a full sine period: returns to its start, so g - y0 = 0 for dimension 1
    demo = torch.stack([2 * MIN_JERK, 0.5 * torch.sin(2 * torch.pi * MIN_JERK)], -1)[None]
    p = fit(demo, 30)
    again = rollout(p.w, p.g, p.y0, p.dy0)
    assert (again - demo).abs().max() < 1e-5
    # with g fixed to the last point the closed dimension cannot be shaped at all
    fixed = fit(demo, 30, fit_goal=False)
    assert (rollout(fixed.w, fixed.g, fixed.y0, fixed.dy0) - demo).abs().max() > 0.1


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        fit(torch.zeros(2, 2, 2, 2), 5)
    with pytest.raises(ValueError, match="unknown fit method"):
        fit(torch.zeros(1, 10, 2), 5, method="gmr")
