"""Each sub-step is its own PPO sample: its stored log-probability and its ratio by hand.

The authors' code sampled only sub-action 0 and repeated it, and compared sub-step 0's
stored log-probability with sub-step j's; here each sample's log-probability is the Gaussian
around its own DMP sub-step action, computed by hand from the DMP below.
"""

import copy
import math

import numpy as np
import pytest
import torch

from ndp_il.dmp import step_rollout
from ndp_il.envs.registry import task_spec
from ndp_il.rl.settings import RLSettings
from ndp_il.rl.training import make_vec_env, new_model


def by_hand_log_prob(policy, obs, actions):
    """log N(a; mu_j, exp(log_std)^2) with mu_j the DMP's sub-step j action, written out."""
    k, dmp, y = policy.k, policy.dmp, task_spec(policy.task).y
    assert (y.y_start, y.step, y.command_in_s) == (18, 0.2, 24)  # Throw's, written out below
    with torch.no_grad():
        head = policy.action_net(policy.mlp_extractor.policy_net(obs["s"]))
        y0 = torch.cat([obs["start_state"][:, 18:24] / 0.2, obs["start_state"][:, 24:25]], 1)
        du = torch.cat([obs["previous_action"][:, :6], torch.zeros_like(y0[:, 6:])], 1)
        n = dmp["n_basis"]
        g = y0 + k * head[:, :7]
        w = dmp["w_scale"] * k * head[:, 7:].reshape(-1, 7, n)
        path = step_rollout(w, g, y0, du * k, m=dmp["m"], k=k, alpha_z=dmp["alpha_z"],
                            scale_forcing=False).y
        previous = torch.cat([y0[:, None, :6], path[:, :-1, :6]], 1)
        means = torch.cat([path[..., :6] - previous, path[..., 6:]], -1)
        j = obs["substep"].argmax(1)
        mu = means[torch.arange(len(j)), j]
        log_std = policy.log_std.detach()
        z = (actions - mu) / log_std.exp()
        return (-0.5 * z ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(1), mu, j


@pytest.fixture(scope="module")
def one_update():
    torch.manual_seed(0)
    settings = RLSettings(task="throw", algo="ndp", steps=60, n_steps=60, batch_size=20,
                          n_epochs=3, seed=3).resolved()
    venv = make_vec_env(settings)
    model = new_model(settings, venv)
    holder = {}

    from stable_baselines3.common.callbacks import BaseCallback

    class KeepOld(BaseCallback):
        def _on_step(self):
            return True

        def _on_rollout_end(self):  # the rollout is stored, the update not done yet
            holder["old"] = copy.deepcopy(self.model.policy)

    model.learn(60, callback=KeepOld())
    buffer = model.rollout_buffer
    n = buffer.buffer_size  # one env: (n, 1, ...) rows of the rollout, in step order
    obs = {key: torch.as_tensor(value).reshape(n, -1)
           for key, value in buffer.observations.items()}
    actions = torch.as_tensor(buffer.actions).reshape(n, -1)
    stored = torch.as_tensor(buffer.log_probs).reshape(n)
    yield model, holder["old"], obs, actions, stored
    venv.close()


def test_stored_log_prob_of_every_sub_step_is_its_own_gaussian(one_update):
    _, old, obs, actions, stored = one_update
    hand, _, j = by_hand_log_prob(old, obs, actions)
    assert set(j.tolist()) == set(range(5))  # every sub-step index is in the rollout
    torch.testing.assert_close(stored, hand.float(), rtol=0, atol=2e-4)


def test_ppo_ratio_of_sub_step_j_uses_its_own_stored_log_prob(one_update):
    model, old, obs, actions, stored = one_update
    with torch.no_grad():
        _, new_log_prob, _ = model.policy.evaluate_actions(obs, actions)
    ratio = torch.exp(new_log_prob - stored)
    hand_old, _, j = by_hand_log_prob(old, obs, actions)
    hand_new, _, _ = by_hand_log_prob(model.policy, obs, actions)
    torch.testing.assert_close(ratio, torch.exp(hand_new - hand_old).float(), rtol=1e-3,
                               atol=1e-4)
    assert not torch.allclose(ratio, torch.ones_like(ratio))  # the update moved the policy
    # the authors' ratio (sub-step 0's stored log-prob for every sub-step) is another one
    chunk0 = torch.nonzero(j == 0).flatten()
    first = chunk0[torch.searchsorted(chunk0, torch.arange(len(j)), right=True) - 1]
    later = j > 0
    authors = torch.exp(new_log_prob - stored[first])
    assert not torch.allclose(authors[later], ratio[later], rtol=1e-3)


def test_each_sub_step_draws_its_own_noise(one_update):
    _, old, obs, actions, _ = one_update
    _, mu, j = by_hand_log_prob(old, obs, actions)
    noise = (actions - mu).numpy()
    starts = np.flatnonzero(j.numpy() == 0)
    chunk = noise[starts[0]:starts[0] + 5]
    assert len(chunk) == 5 and not np.allclose(chunk[0], chunk[1:])  # not one sample, repeated
