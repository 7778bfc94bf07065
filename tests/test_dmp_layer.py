import pytest
import torch
from conftest import random_dmp_inputs

from ndp_il.dmp import DMPLayer, rollout, rollout_states


def test_layer_matches_functional_rollout():
    w, g, y0, dy0 = random_dmp_inputs(4, 2, 30, dtype=torch.float32)
    layer = DMPLayer(30)
    assert layer.method == "fast"
    assert torch.allclose(layer(w, g, y0, dy0), rollout(w, g, y0, dy0), rtol=1e-5, atol=1e-4)
    states = layer.states(w, g, y0, dy0)
    ref = rollout_states(w.double(), g.double(), y0.double(), dy0.double(), method="reference")
    for a, r in zip(states, ref, strict=True):
        assert ((a.double() - r).abs().max() / r.abs().max()) < 1e-4


def test_responses_move_with_the_module_and_stay_out_of_the_state_dict():
    layer = DMPLayer(10, 50)
    assert "responses" not in layer.state_dict()
    layer = layer.to(torch.float64)
    assert layer.responses.dtype == torch.float64
    w, g, y0, dy0 = random_dmp_inputs(2, 3, 10)
    ref = rollout(w, g, y0, dy0, n_steps=50, method="reference")
    assert ((layer(w, g, y0, dy0) - ref).abs().max() / ref.abs().max()) < 1e-9


def test_only_g_mode_ignores_weights():
    w, g, y0, dy0 = random_dmp_inputs(3, 2, 8)
    layer = DMPLayer(8, mode="only_g").double()
    expected = rollout(torch.zeros_like(w), g, y0, dy0)
    assert torch.allclose(layer(None, g, y0, dy0), expected)
    assert torch.allclose(layer(w, g, y0, dy0), expected)


def test_learned_alpha_mode_is_trainable_and_clamped():
    w, g, y0, dy0 = random_dmp_inputs(3, 2, 8)
    layer = DMPLayer(8, n_steps=40, mode="learned_alpha", alpha_z=25.0).double()
    assert layer.method == "reference"
    assert isinstance(layer.alpha_z, torch.nn.Parameter)
    out = layer(w, g, y0, dy0)
    assert torch.allclose(out, rollout(w, g, y0, dy0, n_steps=40))
    out.square().mean().backward()
    assert layer.alpha_z.grad is not None and layer.alpha_z.grad != 0
    # per-sample alpha from a network is clamped to the bounds
    huge = torch.full((3, 1), 1e3, dtype=torch.float64)
    assert torch.allclose(layer(w, g, y0, dy0, alpha_z=huge),
                          rollout(w, g, y0, dy0, n_steps=40, alpha_z=torch.tensor(30.0)))


def test_layer_rejects_bad_configuration_and_shapes():
    with pytest.raises(ValueError, match="unknown DMP mode"):
        DMPLayer(5, mode="goal_only")
    with pytest.raises(ValueError, match="learned_alpha"):
        DMPLayer(5, mode="learned_alpha", method="fast")
    layer = DMPLayer(5).double()
    w, g, y0, dy0 = random_dmp_inputs(2, 2, 6)
    with pytest.raises(ValueError, match="basis weights"):
        layer(w, g, y0, dy0)
    with pytest.raises(ValueError, match="alpha_z"):
        layer(w[..., :5], g, y0, dy0, alpha_z=torch.ones(2, 2))
