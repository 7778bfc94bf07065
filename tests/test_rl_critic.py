"""The multi-action critic: sub-step j reads value head j; with one head every j reads it."""

import pytest
import torch

from ndp_il.rl.settings import RLSettings
from ndp_il.rl.training import make_vec_env, new_model


@pytest.mark.parametrize("algo", ["ndp", "ppo-multi"])
@pytest.mark.parametrize("heads", [5, 1])
def test_sub_step_j_reads_its_own_value_head(algo, heads):
    settings = RLSettings(task="throw", algo=algo, steps=8, n_steps=8, batch_size=4,
                          critic_heads=heads).resolved()
    venv = make_vec_env(settings)
    policy = new_model(settings, venv).policy
    venv.close()
    assert policy.value_net.out_features == heads
    with torch.no_grad():  # head i answers 10 i + 3, whatever the observation
        policy.value_net.weight.zero_()
        policy.value_net.bias.copy_(10.0 * torch.arange(heads) + 3.0)
    batch = 5
    obs = {key: torch.randn(batch, *space.shape) for key, space in
           policy.observation_space.spaces.items()}
    obs["substep"] = torch.eye(5)  # sample j at sub-step j
    expected = 10.0 * torch.arange(5.0) + 3.0 if heads == 5 else torch.full((5,), 3.0)
    with torch.no_grad():
        _, values, _ = policy(obs)
        evaluated, _, _ = policy.evaluate_actions(obs, torch.zeros(batch, 7))
        predicted = policy.predict_values(obs)
    for got in (values, evaluated, predicted):
        torch.testing.assert_close(got[:, 0], expected)
