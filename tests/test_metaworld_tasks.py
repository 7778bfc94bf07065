import metaworld
import numpy as np
import pytest

from ndp_il.envs.metaworld_tasks import (
    METAWORLD_TASKS,
    SoccerDribblePolicy,
    make_metaworld_env,
    scripted_policy,
)

# metaworld's own scripted policies warn about their gains; not our concern
pytestmark = pytest.mark.filterwarnings("ignore:Constant\\(s\\) may be too high")


@pytest.fixture(scope="module")
def push():
    return make_metaworld_env("push", seed=0)


def scripted_episode(env, policy, seed=None, max_steps=500):
    obs, _ = env.reset(seed=seed)
    for _ in range(max_steps):
        obs, _, terminated, truncated, info = env.step(policy.get_action(obs))
        if info["is_success"] or terminated or truncated:
            break
    return info


def test_spaces(push):
    obs, info = push.reset(seed=1)
    assert obs.shape == (39,) and obs.dtype == np.float32
    assert push.observation_space.shape == (39,) and push.observation_space.dtype == np.float32
    assert push.observation_space.contains(obs)
    assert push.action_space.shape == (4,) and push.action_space.dtype == np.float32
    assert np.all(push.action_space.low == -1) and np.all(push.action_space.high == 1)
    assert info["is_success"] is False
    np.testing.assert_allclose(obs[36:39], push.unwrapped._target_pos, atol=1e-6)  # goal shown


@pytest.mark.slow
def test_a_new_goal_every_episode_and_seeds_repeat_them():
    a = make_metaworld_env("push", seed=5)
    b = make_metaworld_env("push", seed=5)
    goals_a = [a.reset()[0][36:39] for _ in range(4)]
    goals_b = [b.reset()[0][36:39] for _ in range(4)]
    np.testing.assert_array_equal(goals_a, goals_b)
    assert len({tuple(g) for g in goals_a}) == 4
    first, _ = a.reset(seed=11)
    again, _ = b.reset(seed=11)
    np.testing.assert_array_equal(first, again)
    assert metaworld._N_GOALS == 50  # the module global is put back


def test_same_seed_same_rollout(push):
    other = make_metaworld_env("push", seed=0)
    obs_a, _ = push.reset(seed=3)
    obs_b, _ = other.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    for action in np.random.default_rng(1).uniform(-1, 1, (15, 4)).astype(np.float32):
        step_a, step_b = push.step(action), other.step(action)
        np.testing.assert_array_equal(step_a[0], step_b[0])
        assert step_a[1] == step_b[1]


def test_max_steps_truncates():
    env = make_metaworld_env("faucet", seed=0, max_steps=12)
    env.reset()
    flags = [env.step(np.zeros(4, dtype=np.float32))[3] for _ in range(12)]
    assert flags == [False] * 11 + [True]
    env.reset()  # and a next episode starts fine
    assert env.step(np.zeros(4, dtype=np.float32))[3] is False


@pytest.mark.slow
@pytest.mark.parametrize("task", ["push", "soccer", "faucet"])
def test_scripted_policy_succeeds(task):
    env = make_metaworld_env(task, seed=0)
    policy = scripted_policy(task)
    wins = 0
    for _ in range(5):
        info = scripted_episode(env, policy)
        assert info["is_success"] == bool(info["success"])
        wins += info["is_success"]
        assert info["success_once"] == info["is_success"]
    assert wins >= 4


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(METAWORLD_TASKS))
def test_zero_policy_fails(task):
    env = make_metaworld_env(task, seed=2, max_steps=40)
    env.reset()
    for _ in range(40):
        *_, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert info["is_success"] is False and info["success_once"] is False
    assert truncated


def test_terminate_on_success():
    env = make_metaworld_env("faucet", seed=0, terminate_on_success=True)
    policy = scripted_policy("faucet")
    obs, _ = env.reset()
    for _ in range(500):
        obs, _, terminated, truncated, info = env.step(policy.get_action(obs))
        if terminated or truncated:
            break
    assert terminated and info["is_success"]


def test_soccer_dribble_policy_rejects_unknown_parameters():
    with pytest.raises(ValueError, match="speed"):
        SoccerDribblePolicy(speed=1.0)


@pytest.mark.slow
def test_soccer_dribble_misses_when_pushing_away_from_the_goal():
    env = make_metaworld_env("soccer", seed=0)
    policy = SoccerDribblePolicy()
    obs, _ = env.reset(seed=3)
    for _ in range(150):  # the same controller, told the goal is behind the ball
        wrong = obs.copy()
        wrong[36:38] = 2 * obs[4:6] - obs[36:38]
        obs, *_, info = env.step(policy.get_action(wrong))
    assert info["success_once"] is False


def test_unknown_task():
    with pytest.raises(ValueError, match="push"):
        make_metaworld_env("reach")
    with pytest.raises(ValueError):
        scripted_policy("reach")


@pytest.mark.slow
def test_render_corner_camera_upright():
    env = make_metaworld_env("faucet", seed=0, render_mode="rgb_array", width=64, height=48)
    env.reset()
    try:
        frame = env.render()
    except Exception as exc:  # no usable OpenGL (EGL) here
        pytest.skip(f"offscreen rendering unavailable: {exc}")
    env.upright = False
    raw = env.render()
    env.close()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 5
    np.testing.assert_array_equal(frame, raw[::-1, ::-1])  # corner is mounted upside down
