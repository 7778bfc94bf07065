import math
from pathlib import Path

import numpy as np
import pytest

from ndp_il.envs import jaco
from ndp_il.envs.jaco import OBS_LAYOUT, JacoPickEnv, JacoThrowEnv
from ndp_il.envs.jaco_scene import ARM_JOINTS, BIN_HALF, FINGER_JOINTS, HOME_Q, jaco_asset_dir
from ndp_il.envs.jaco_scripted import scripted_pick_action, scripted_throw_action

ENVS = [JacoPickEnv, JacoThrowEnv]


def run(env, policy, seed, steps=None):
    obs, info = env.reset(seed=seed)
    infos, rewards = [info], []
    for _ in range(steps or env.max_steps):
        obs, reward, terminated, truncated, info = env.step(policy(env))
        infos.append(info)
        rewards.append(reward)
        if terminated or truncated:
            break
    return obs, rewards, infos


def do_nothing(env):
    return np.zeros(7, dtype=np.float32)


def test_assets_come_from_the_installed_dm_control():
    folder = jaco_asset_dir()
    assert (folder / "jaco_hand.xml").is_file() and (folder / "meshes_decimated").is_dir()
    assert "site-packages" in folder.parts  # read from the installed wheel, never copied
    repo = Path(__file__).resolve().parents[1]
    assert not list((repo / "ndp_il").rglob("*.stl"))


def test_home_pose_puts_the_pinch_site_above_the_cube_pointing_down():
    env = JacoPickEnv()
    env.reset(seed=0)
    pinch = env.pinch_pos
    np.testing.assert_allclose(pinch, [0.5, 0.0, 0.1], atol=0.01)
    z_axis = env.data.site_xmat[env._pinch].reshape(3, 3)[:, 2]
    assert z_axis @ np.array([0.0, 0.0, -1.0]) > 0.999
    model = env.model
    for i, name in enumerate(ARM_JOINTS):
        joint = model.joint(name)
        if joint.limited:
            lo, hi = joint.range
            assert lo < HOME_Q[i] < hi
    np.testing.assert_allclose(env.arm_q, HOME_Q, atol=1e-9)
    # the attached assets keep their radian joint ranges
    np.testing.assert_allclose(model.joint("joint_2").range, [0.820305, 5.462881])
    np.testing.assert_allclose(model.joint(FINGER_JOINTS[0]).range, [0.15, 1.35])
    assert model.opt.timestep == pytest.approx(0.01)


@pytest.mark.parametrize("cls", ENVS)
def test_spaces_and_observation_layout(cls):
    env = cls()
    obs, info = env.reset(seed=1)
    assert env.action_space.shape == (7,) and env.action_space.dtype == np.float32
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    dim = 35 if cls is JacoThrowEnv else 32
    assert obs.shape == (dim,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert info["is_success"] is False
    obs, *_ = env.step(env.action_space.sample())
    np.testing.assert_allclose(obs[OBS_LAYOUT["arm_q"]], env.arm_q, atol=1e-5)
    np.testing.assert_allclose(obs[OBS_LAYOUT["arm_target"]], env.arm_target, atol=1e-5)
    np.testing.assert_allclose(obs[OBS_LAYOUT["finger_com"]], env.finger_com, atol=1e-5)
    np.testing.assert_allclose(obs[OBS_LAYOUT["cube_pos"]], env.cube_pos, atol=1e-5)
    assert obs[OBS_LAYOUT["time"]] == pytest.approx([1 / env.max_steps])
    if cls is JacoThrowEnv:
        np.testing.assert_allclose(
            obs[OBS_LAYOUT["cube_to_bin"]], env.bin_target - env.cube_pos, atol=1e-5
        )


@pytest.mark.parametrize("cls", ENVS)
def test_seed_gives_identical_start_and_rollout(cls):
    a, b = cls(), cls(seed=7)
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset()  # the constructor's seed
    np.testing.assert_array_equal(obs_a, obs_b)
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 7)).astype(np.float32)
    for action in actions:
        step_a, step_b = a.step(action), b.step(action)
        np.testing.assert_array_equal(step_a[0], step_b[0])
        assert step_a[1] == step_b[1]
    other, _ = cls().reset(seed=8)
    assert not np.array_equal(obs_a, other)


@pytest.mark.parametrize("cls", ENVS)
def test_random_rollout_runs_and_truncates(cls):
    env = cls()
    env.action_space.seed(0)
    obs, rewards, infos = run(env, lambda e: e.action_space.sample(), seed=3)
    assert len(rewards) == env.max_steps == 50
    assert np.all(np.isfinite(rewards)) and np.all(np.isfinite(obs))
    assert all(isinstance(info["is_success"], bool) for info in infos)
    assert np.all(env.arm_target >= env.target_low) and np.all(env.arm_target <= env.target_high)


def test_gravity_compensation_holds_the_start_pose():
    env = JacoPickEnv()
    run(env, do_nothing, seed=0)
    np.testing.assert_allclose(env.arm_q, HOME_Q, atol=0.01)


def test_scripted_pick_succeeds():
    env = JacoPickEnv()
    wins = 0
    for seed in range(3):
        _, rewards, infos = run(env, scripted_pick_action, seed=seed)
        wins += infos[-1]["is_success"]
        assert env.cube_pos[2] > 0.2  # lifted, not pushed
    assert wins >= 2


def test_pick_does_nothing_fails():
    env = JacoPickEnv()
    for seed in range(2):
        _, rewards, infos = run(env, do_nothing, seed=seed)
        assert not any(info["is_success"] for info in infos)
        assert env.cube_pos[2] == pytest.approx(jaco.CUBE_HALF, abs=0.005)


def test_pick_success_needs_the_cube_near_the_fingers():
    env = JacoPickEnv()
    env.reset(seed=0)
    qadr = env._cube_qadr
    env.data.qpos[qadr:qadr + 3] = [0.0, -0.6, 0.3]  # high up, far from the hand
    env.data.qvel[:] = 0
    _, reward, _, _, info = env.step(np.zeros(7))
    assert reward == 0.0 and info["is_success"] is False


def test_scripted_throw_reaches_the_bin():
    env = JacoThrowEnv()
    wins = 0
    for seed in range(3):
        _, rewards, infos = run(env, scripted_throw_action, seed=seed)
        wins += infos[-1]["is_success"]
        if infos[-1]["is_success"]:
            assert rewards[-1] == pytest.approx(jaco.THROW_REWARD)
        # thrown, not carried: the bin is out of reach
        assert np.linalg.norm(env.pinch_pos[:2] - env.bin_pos[:2]) > 0.4
    assert wins >= 2


def test_throw_does_nothing_fails():
    env = JacoThrowEnv()
    for seed in range(2):
        _, rewards, infos = run(env, do_nothing, seed=seed)
        assert not any(info["is_success"] or info["cube_in_bin"] for info in infos)
        assert max(rewards) < 5.0


def place_cube(env, offset, velocity=(0.0, 0.0, 0.0)):
    env.reset(seed=4)
    qadr, vadr = env._cube_qadr, env._cube_vadr
    env.data.qpos[qadr:qadr + 3] = env.bin_target + np.asarray(offset)
    env.data.qpos[qadr + 3:qadr + 7] = [math.cos(env.bin_yaw / 2), 0, 0, math.sin(env.bin_yaw / 2)]
    env.data.qvel[:] = 0
    env.data.qvel[vadr:vadr + 3] = velocity
    return env.step(np.zeros(7))


def test_throw_success_predicate():
    env = JacoThrowEnv()
    _, reward, _, _, info = place_cube(env, (0.0, 0.0, 0.0))
    assert info["is_success"] and info["cube_in_bin"] and reward == jaco.THROW_REWARD
    # outside the footprint (beyond the open side, towards the robot)
    c, s = math.cos(env.bin_yaw), math.sin(env.bin_yaw)
    out = -(BIN_HALF + 0.06)
    _, reward, _, _, info = place_cube(env, (c * out, s * out, -0.01))
    assert not info["is_success"] and not info["cube_in_bin"] and reward < jaco.THROW_REWARD
    # still flying over the bin: inside the footprint but above the walls
    _, _, _, _, info = place_cube(env, (0.0, 0.0, 0.3))
    assert not info["is_success"] and not info["cube_in_bin"]
    # in the bin but moving fast
    _, _, _, _, info = place_cube(env, (0.0, 0.0, 0.0), velocity=(0.0, 0.0, 2.0))
    assert not info["is_success"]


def test_throw_reward_is_dense_in_the_distance():
    env = JacoThrowEnv()
    env.reset(seed=2)
    _, r_start, *_ = env.step(np.zeros(7))
    assert 0.0 <= r_start < 1.0
    _, r_near, _, _, info = place_cube(env, (-0.3, 0.0, 0.0))
    assert not info["cube_in_bin"] and 20.0 < r_near < jaco.THROW_REWARD


def test_bin_noise_and_orientation():
    env = JacoThrowEnv()
    positions = []
    for seed in range(5):
        env.reset(seed=seed)
        positions.append(env.bin_pos)
        assert env.bin_yaw == pytest.approx(math.atan2(env.bin_pos[1], env.bin_pos[0]))
    positions = np.array(positions)
    assert np.all(np.abs(positions[:, 0] - 1.5) <= 0.05 + 1e-9)
    assert np.all(np.abs(positions[:, 1]) <= 0.10 + 1e-9)
    assert len(np.unique(positions[:, 1])) == 5


def test_bad_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        JacoPickEnv(render_mode="human")
    with pytest.raises(ValueError, match="camera"):
        JacoPickEnv(camera="nope")


def test_render_rgb_array():
    env = JacoThrowEnv(render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as exc:  # no usable OpenGL (EGL) here
        pytest.skip(f"offscreen rendering unavailable: {exc}")
    again = env.render()
    env.close()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image
    np.testing.assert_array_equal(frame, again)
    assert JacoPickEnv().render() is None  # no render mode
