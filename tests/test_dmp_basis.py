import math

import pytest
import torch

from ndp_il.dmp import KERNELS, basis_activations, centres, forcing_basis, phase, widths


def test_centres_and_widths_follow_the_reference():
    c = centres(30)
    assert c[0] == pytest.approx(1.0)
    assert c[-1] == pytest.approx(math.exp(-1.0))
    assert torch.all(c[1:] < c[:-1])
    assert torch.allclose(widths(30), 30**1.5 / c)


@pytest.mark.parametrize("alpha_x,tau,steps", [(1.0, 1.0, 300), (2.0, 0.5, 50)])
def test_phase_is_the_euler_decay(alpha_x, tau, steps):
    x = phase(steps, alpha_x, tau)
    dt = tau / steps
    expected = (1 - alpha_x * dt / tau) ** torch.arange(steps + 1, dtype=torch.float64)
    assert x[0] == 1.0
    assert torch.allclose(x, expected, rtol=1e-12)


@pytest.mark.parametrize("kernel", KERNELS)
def test_forcing_basis_rows_are_normalised_and_scaled_by_phase(kernel):
    phi = forcing_basis(100, 12, kernel=kernel)
    x = phase(100)
    assert phi.shape == (101, 12)
    assert torch.allclose(phi.sum(-1), x, rtol=1e-12)
    assert torch.all(basis_activations(x, 12, kernel=kernel) >= 0)


def test_gaussian_peaks_at_its_centre():
    c = centres(10)
    psi = basis_activations(c, 10)
    assert torch.allclose(psi.diagonal(), torch.ones(10, dtype=torch.float64))


def test_unknown_kernel_is_refused():
    with pytest.raises(ValueError, match="unknown DMP kernel"):
        forcing_basis(10, 5, kernel="cubic")
