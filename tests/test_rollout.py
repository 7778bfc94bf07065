"""The one episode loop and the one success predicate that every evaluation uses."""

import numpy as np
import pytest

from ndp_il.envs.registry import TASKS, judge_success, make_env, task_spec
from ndp_il.envs.rollout import run_episode
from ndp_il.envs.runner import evaluate_policy


def test_success_is_judged_at_the_last_step_for_jaco_and_any_step_for_metaworld():
    assert task_spec("pick").episode_success([True, False]) is False
    assert task_spec("pick").episode_success([False, True]) is True
    assert task_spec("push").episode_success([True, False]) is True
    assert task_spec("push").episode_success([False, False]) is False
    assert judge_success([], True) is False and judge_success([], False) is False
    assert [task_spec(t).success_at_any_step for t in TASKS] == [False, False, True, True, True]


def test_run_episode_stops_after_success_and_at_max_steps():
    env = make_env("pick", seed=0)
    zero = np.zeros(task_spec("pick").act_dim, np.float32)
    episode = run_episode(env, lambda s: zero, 3, success_at_any_step=False, max_steps=7)
    assert len(episode) == len(episode.states) == len(episode.rewards) == 7
    assert episode.seed == 3 and episode.success is False
    full = run_episode(env, lambda s: zero, 3, success_at_any_step=False)
    assert len(full) == task_spec("pick").max_steps  # the env's own end of episode
    np.testing.assert_array_equal(np.stack(full.states[:7]), np.stack(episode.states))
    env.close()


def test_a_non_finite_action_is_refused():
    from ndp_il.core.errors import NdpError

    env = make_env("pick", seed=0)
    with pytest.raises(NdpError, match="non-finite action at step 0"):
        run_episode(env, lambda s: np.full(7, np.nan), 0, success_at_any_step=False)
    env.close()


def test_expert_evaluation_is_the_policy_evaluation_and_is_seeded():
    from ndp_il.experts import evaluate_expert, load_expert

    expert = load_expert("pick")
    a = evaluate_expert(expert, "pick", episodes=3, seed=10_000)
    b = evaluate_policy("pick", expert.act, 3, 10_000)
    assert a == b
    assert [e["seed"] for e in a["per_episode"]] == [10_000, 10_001, 10_002]
    assert a["success_rate"] == np.mean([e["success"] for e in a["per_episode"]])
    resets = []
    evaluate_policy("pick", expert.act, 2, 5, reset=lambda: resets.append(1))
    assert resets == [1, 1]  # a policy's reset() before every episode
