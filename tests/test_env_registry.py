import gymnasium as gym
import numpy as np
import pytest

from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import TASK_SPECS, TASKS, TaskSpec, make_env, register_envs, task_spec


def test_tasks_and_specs():
    assert TASKS == ("throw", "pick", "push", "soccer", "faucet")
    assert set(TASK_SPECS) == set(TASKS)
    for name, spec in TASK_SPECS.items():
        assert isinstance(spec, TaskSpec) and spec.name == name
        assert spec.env_id == f"ndp_il/{name.capitalize()}-v0"
        assert spec.description and "\n" not in spec.description
    assert TASK_SPECS["throw"].description == "throw the cube into the bin"
    assert (TASK_SPECS["pick"].max_steps, TASK_SPECS["pick"].control_hz) == (50, 20.0)
    assert (TASK_SPECS["push"].max_steps, TASK_SPECS["push"].control_hz) == (500, 80.0)


def test_unknown_task_is_a_one_line_ndp_error():
    with pytest.raises(NdpError) as err:
        make_env("juggle")
    message = str(err.value)
    assert "\n" not in message and "juggle" in message
    for name in TASKS:
        assert name in message
    with pytest.raises(NdpError):
        task_spec("Pick")


def test_register_envs_is_idempotent():
    ids = register_envs()
    assert register_envs() == ids == [TASK_SPECS[name].env_id for name in TASKS]
    for env_id in ids:
        assert env_id in gym.registry


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pick", "throw", "faucet"])
def test_make_env_matches_spec_and_seed(name):
    spec = task_spec(name)
    a, b = make_env(name, seed=4), make_env(name, seed=4)
    obs_a, info = a.reset()
    obs_b, _ = b.reset()
    np.testing.assert_array_equal(obs_a, obs_b)
    assert obs_a.shape == (spec.obs_dim,) and obs_a.dtype == np.float32
    assert a.action_space.shape == (spec.act_dim,)
    np.testing.assert_array_equal(a.action_space.sample(), b.action_space.sample())
    assert info["is_success"] is False
    *_, info = a.step(a.action_space.sample())
    assert isinstance(info["is_success"], bool)


def test_make_env_passes_options():
    env = make_env("pick", seed=0, max_steps=5)
    env.reset()
    truncated = [env.step(np.zeros(7, dtype=np.float32))[3] for _ in range(5)]
    assert truncated == [False] * 4 + [True]


def test_gym_make_with_registered_ids():
    register_envs()
    env = gym.make("ndp_il/Throw-v0", seed=1)
    obs, _ = env.reset()
    assert obs.shape == (35,)
    direct, _ = make_env("throw", seed=1).reset()
    np.testing.assert_array_equal(obs, direct)
    env = gym.make("ndp_il/Push-v0", max_steps=3)
    env.reset(seed=0)
    assert [env.step(np.zeros(4, dtype=np.float32))[3] for _ in range(3)] == [False, False, True]
