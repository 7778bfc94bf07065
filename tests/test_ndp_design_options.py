"""The robot NDP's design options: start velocity, goal, loss target, temporal ensembling."""

import math

import pytest
import torch

from ndp_il.core.errors import NdpError
from ndp_il.models.ndp_policy import NDPPolicy, NDPPolicyConfig

OBS, ACT = 32, 7  # pick: s and a


def _policy(**options) -> NDPPolicy:
    torch.manual_seed(0)
    return NDPPolicy(NDPPolicyConfig(hidden=16, **options), task="pick").eval()


def _inputs(seed=0, batch=3):
    gen = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(batch, OBS, generator=gen),
            "previous_action": torch.rand(batch, ACT, generator=gen) * 2 - 1}


def test_a_zero_or_predicted_start_ignores_the_previous_actions_velocity():
    inputs, moved = _inputs(), _inputs()
    moved["previous_action"] = moved["previous_action"] * -0.5
    observed = _policy()
    assert not torch.allclose(observed.predict_chunk(inputs)[:, :, :6],
                              observed.predict_chunk(moved)[:, :, :6])
    for start in ("zero", "predicted"):
        policy = _policy(start=start)
        torch.testing.assert_close(policy.predict_chunk(inputs), policy.predict_chunk(moved))


def test_a_predicted_start_is_the_network_s_extra_head():
    zero, predicted = _policy(start="zero"), _policy(start="predicted")
    assert predicted.net[-1].out_features == zero.net[-1].out_features + ACT
    with torch.no_grad():
        predicted.net[-1].weight[-ACT:] = 0.0
        predicted.net[-1].bias[-ACT:] = 0.0  # du = 0: the zero start with the same (g, w)
        zero.net[-1].weight.copy_(predicted.net[-1].weight[:-ACT])
        zero.net[-1].bias.copy_(predicted.net[-1].bias[:-ACT])
        for a, b in zip(zero.net[:-1].parameters(), predicted.net[:-1].parameters(), strict=True):
            a.copy_(b)
    torch.testing.assert_close(zero.predict_chunk(_inputs()), predicted.predict_chunk(_inputs()))


def test_an_absolute_goal_does_not_move_with_the_start():
    inputs = _inputs()
    u0 = torch.zeros(3, ACT)
    for goal, moves in (("relative", True), ("absolute", False)):
        policy = _policy(goal=goal)
        g0, _, _ = policy.dmp_parameters(inputs, u0)
        g1, _, _ = policy.dmp_parameters(inputs, u0 + 2.0)
        assert torch.allclose(g1 - g0, torch.full_like(g0, 2.0)) is moves
        assert torch.allclose(g1, g0) is not moves


def test_the_position_loss_compares_the_dmp_path_with_the_demonstrated_one():
    policy = _policy(target="positions")
    batch = {**_inputs(), "actions": torch.rand(3, 5, ACT) * 2 - 1,
             "mask": torch.tensor([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0], [1, 1, 1, 1, 1]],
                                  dtype=torch.bool)}
    loss, logs = policy.loss(batch)
    u0, path = policy.targets(batch)
    demonstrated = policy.spec.y.path(u0, batch["actions"])
    by_hand = ((path - demonstrated) ** 2).mean(-1)[batch["mask"]].mean()
    torch.testing.assert_close(loss, by_hand)
    assert set(logs) == {"position_mse"}
    steps = _policy(target="actions").loss(batch)[0]  # the action loss differs on it
    assert not torch.isclose(steps, loss)


def test_the_position_loss_falls_when_trained():
    policy = _policy(target="positions").train()
    batch = {**_inputs(batch=16), "actions": torch.rand(16, 5, ACT) * 0.5,
             "mask": torch.ones(16, 5, dtype=torch.bool)}
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    first = None
    for _ in range(60):
        loss, _ = policy.loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        first = float(loss.detach()) if first is None else first
    assert float(loss.detach()) < 0.5 * first


def test_temporal_ensembling_averages_the_plans_that_cover_a_step(monkeypatch):
    m = 0.5
    policy = _policy(ensemble=m)
    k = policy.chunk
    made = []

    def plan(inputs):  # plan t's entry j is 0.01 * (10 t + j) on every action entry
        t = len(made)
        made.append(inputs["previous_action"].clone())
        return (0.01 * (10 * t + torch.arange(k, dtype=torch.float32)))[None, :, None].expand(
            1, k, ACT).clone()

    monkeypatch.setattr(policy, "predict_chunk", plan)
    policy.reset()
    state = {"state": torch.zeros(1, OBS)}
    actions = [policy.select_action(state)[0, 0].item() for _ in range(k + 2)]
    for step, action in enumerate(actions):
        covering = [(t, step - t) for t in range(max(0, step - k + 1), step + 1)]  # oldest 1st
        weights = [math.exp(-m * i) for i in range(len(covering))]
        values = [0.01 * (10 * t + j) for t, j in covering]
        expected = sum(w * v for w, v in zip(weights, values, strict=True)) / sum(weights)
        assert action == pytest.approx(expected, abs=1e-6), step
    assert len(made) == k + 2  # a plan every step
    torch.testing.assert_close(made[3][0, 0], torch.tensor(actions[2]))  # from a_{t-1}


def test_without_ensembling_the_policy_replans_every_k_steps(monkeypatch):
    policy = _policy(ensemble=None)
    calls = []
    original = policy.predict_chunk
    monkeypatch.setattr(policy, "predict_chunk", lambda inputs: calls.append(1) or
                        original(inputs))
    policy.reset()
    for _ in range(2 * policy.chunk):
        policy.select_action({"state": torch.zeros(1, OBS)})
    assert len(calls) == 2


def test_the_default_ndp_trains_on_positions_and_blends_plans_of_at_least_five_steps():
    push = NDPPolicy(NDPPolicyConfig(), task="push")  # push's own k is 1
    assert (push.config.target, push.ensemble, push.k, push.m) == ("positions", 0.01, 5, 35)
    assert NDPPolicy(NDPPolicyConfig(), task="throw").k == 5
    plain = NDPPolicy(NDPPolicyConfig.from_dict({"ensemble": None}), task="push")
    assert (plain.ensemble, plain.k, plain.m) == (None, 1, 7)  # the paper's NDP: every k steps
    assert NDPPolicy(NDPPolicyConfig(k=3), task="push").k == 3  # a k given is kept


@pytest.mark.parametrize(("options", "fragment"), [
    ({"start": "fast"}, "NDPPolicyConfig.start must be one of observed, zero, predicted"),
    ({"goal": "far"}, "NDPPolicyConfig.goal must be one of relative, absolute"),
    ({"target": "joints"}, "NDPPolicyConfig.target must be one of actions, positions"),
    ({"ensemble": -1.0}, "NDPPolicyConfig.ensemble must be a number >= 0"),
])
def test_bad_design_options_are_one_line(options, fragment):
    with pytest.raises(NdpError) as caught:
        NDPPolicyConfig.from_dict(options)
    assert fragment in str(caught.value) and "\n" not in str(caught.value)
