import pytest
import torch

from ndp_il.core.errors import NdpError
from ndp_il.models import MODEL_REGISTRY, build_model, model_class
from ndp_il.models.backbones import ImageEncoder


def test_registry_holds_the_three_digit_models():
    assert {"ndp", "cnn", "cnn-dmp"} <= set(MODEL_REGISTRY)
    with pytest.raises(NdpError, match="unknown model 'resnet'.*cnn-dmp"):
        model_class("resnet")


def test_configs_reject_unknown_keys():
    with pytest.raises(NdpError, match="no option.*n_bases"):
        build_model("ndp", {"n_bases": 10})
    assert build_model("ndp", {"n_basis": 10}).config.n_basis == 10


def test_encoder_is_the_reference_architecture():
    encoder = ImageEncoder()
    convs = [m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size) for c in convs] == \
        [(1, 20, (5, 5)), (20, 50, (5, 5))]
    linears = [m for m in encoder.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == \
        [(800, 200), (200, 100), (100, 200), (200, 128), (128, 64)]
    assert encoder(torch.rand(3, 1, 28, 28)).shape == (3, 64)


@pytest.mark.parametrize("name", ["ndp", "cnn", "cnn-dmp"])
def test_models_predict_trajectories_of_the_right_shape(name):
    model = build_model(name)
    images, y0 = torch.rand(4, 1, 28, 28), torch.randn(4, 2)
    y = model(images, y0)
    assert y.shape == (4, 301, 2)
    if name != "cnn":  # the DMP models start exactly at the known y0
        assert torch.allclose(y[:, 0], y0)


def test_ndp_gradients_reach_the_encoder_through_the_dmp():
    model = build_model("ndp")
    batch = {"image": torch.rand(2, 1, 28, 28), "y0": torch.zeros(2, 2),
             "trajectory": torch.randn(2, 301, 2)}
    loss, logs = model.loss(batch)
    loss.backward()
    assert logs["trajectory_mse"] > 0
    assert model.encoder.conv[0].weight.grad.abs().sum() > 0


def test_cnn_dmp_targets_reproduce_demonstrations_and_scale_to_unit_range():
    model = build_model("cnn-dmp")
    t = torch.linspace(0, 1, 301)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    demos = torch.stack([torch.stack([s * a, torch.sin(3 * s) * a], -1) for a in (1.0, -0.5, 2.0)])
    raw = model.fit_targets(demos)
    assert raw.shape == (3, 62)
    model.set_bounds(raw)
    scaled = model.scale(raw)
    assert scaled.min() >= -1 and scaled.max() <= 1
    assert torch.allclose(model.unscale(scaled), raw, rtol=1e-4, atol=1e-3)
    rebuilt = model.dmp(raw[:, 2:].view(3, 2, 30), raw[:, :2], demos[:, 0])
    assert (rebuilt - demos).abs().max() < 0.05  # the ridge fit is close, not exact


def test_the_declared_names_are_exactly_the_registered_classes_and_stay_torch_free():
    import subprocess
    import sys

    from ndp_il.models import DECLARED

    registered = {(name, kind) for name, kinds in MODEL_REGISTRY.items() for kind in kinds}
    assert registered == {(name, kind) for kind, names in DECLARED.items() for name in names}
    probe = ("import sys; from ndp_il.models.registry import model_names; "
             "print(model_names('robot'), 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True).stdout
    assert out.split("] ")[1].strip() == "False", out
