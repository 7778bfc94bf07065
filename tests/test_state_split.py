"""Collected datasets follow LeRobot's state convention and record the MuJoCo state."""

import json

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

import ndp_il.collection.collect as collect_module
from ndp_il.collection.collect import collect
from ndp_il.core.errors import NdpError
from ndp_il.data.backend import video_backend
from ndp_il.data.robot_dataset import load_robot_dataset
from ndp_il.envs.jaco_scripted import scripted_pick_action
from ndp_il.envs.registry import TASK_SPECS, TASKS, make_env
from ndp_il.envs.rollout import run_episode
from ndp_il.envs.sim_state import set_sim_state, sim_state, sim_state_names


class ScriptedPick:
    """The scripted pick controller of the env it is bound to."""

    env = None

    def __call__(self, obs):
        return scripted_pick_action(self.env)


@pytest.fixture
def scripted(monkeypatch):
    policy = ScriptedPick()
    real_make_env = collect_module.make_env

    def make_env_bound(*args, **kwargs):
        policy.env = real_make_env(*args, **kwargs)
        return policy.env

    monkeypatch.setattr(collect_module, "make_env", make_env_bound)
    return policy


@pytest.mark.parametrize("task", TASKS)
def test_every_entry_of_s_and_a_has_a_name_and_the_split_covers_s(task):
    spec = TASK_SPECS[task]
    assert len(spec.observation_names) == spec.obs_dim
    assert len(set(spec.observation_names)) == spec.obs_dim
    assert len(spec.action_names) == spec.act_dim
    assert sorted(spec.robot_index + spec.environment_index) == list(range(spec.obs_dim))
    names = [spec.observation_names[i] for i in spec.environment_index]
    assert all(n.split("_")[0] in ("cube", "bin", "obj0", "obj1", "prev", "goal") for n in names)


def test_collected_state_is_split_with_names_and_reads_back_as_s(tmp_path, scripted):
    collect("pick", tmp_path / "pick", 2, scripted, seed=3, progress=False)
    info = json.loads((tmp_path / "pick" / "meta" / "info.json").read_text())["features"]
    spec = TASK_SPECS["pick"]
    state, environment = info["observation.state"], info["observation.environment_state"]
    assert state["shape"] == [29] and len(state["names"]) == 29
    assert environment["names"] == ["cube_x", "cube_y", "cube_z"]
    assert info["action"]["names"] == list(spec.action_names)

    # the same episode rolled out directly: the loader gives back exactly its observations
    env = make_env("pick", seed=3)
    scripted.env = env
    direct = run_episode(env, scripted, 3, success_at_any_step=False)
    demos = load_robot_dataset(tmp_path / "pick")
    np.testing.assert_array_equal(demos.states[0], np.asarray(direct.states, np.float32))

    ds = LeRobotDataset("local/pick", root=tmp_path / "pick", video_backend=video_backend())
    item = ds[10]
    np.testing.assert_array_equal(item["observation.environment_state"].numpy(),
                                  demos.states[0][10, list(spec.environment_index)])


def test_sim_state_holds_qpos_and_qvel_of_each_frame(tmp_path, scripted):
    collect("pick", tmp_path / "pick", 1, scripted, seed=5, progress=False)
    info = json.loads((tmp_path / "pick" / "meta" / "info.json").read_text())["features"]
    names = info["sim_state"]["names"]
    assert info["sim_state"]["dtype"] == "float64"
    ds = LeRobotDataset("local/pick", root=tmp_path / "pick", video_backend=video_backend())
    cube = [names.index(f"qpos.cube_free.{i}") for i in range(3)]
    for t in (0, 25, 49):
        item = ds[t]
        x_sim = item["sim_state"].numpy()
        # the cube's free joint is where the observation says the cube is (s reads the body
        # positions of the last kinematics pass, qpos is one integration step further: < 2 mm)
        np.testing.assert_allclose(x_sim[cube], item["observation.environment_state"].numpy(),
                                   atol=2e-3)
    env = make_env("pick", seed=0)
    env.reset(seed=0)
    assert sim_state_names(env) == names
    set_sim_state(env, ds[30]["sim_state"].numpy())
    np.testing.assert_array_equal(sim_state(env), ds[30]["sim_state"].numpy())
    np.testing.assert_allclose(env.unwrapped.cube_pos, ds[30]["sim_state"].numpy()[cube],
                               atol=1e-12)  # after mj_forward the two agree exactly
    with pytest.raises(NdpError, match="has 31 entries"):
        set_sim_state(env, np.zeros(3))


@pytest.mark.slow
def test_a_dataset_collected_before_the_split_still_loads_and_resumes(tmp_path, scripted,
                                                                       monkeypatch):
    real_features = collect_module.robot_features

    def old_features(spec, sim_names=None, camera=None, image_shape=None, image_format="video"):
        """The features ``collect`` wrote before the split: all of s in observation.state."""
        features = real_features(spec, None, camera, image_shape, image_format)
        features.pop("observation.environment_state")
        features["observation.state"] = {"dtype": "float32", "shape": (spec.obs_dim,),
                                         "names": None}
        return features

    monkeypatch.setattr(collect_module, "robot_features", old_features)
    collect("pick", tmp_path / "old", 1, scripted, seed=1, progress=False)
    monkeypatch.undo()
    info = json.loads((tmp_path / "old" / "meta" / "info.json").read_text())["features"]
    assert info["observation.state"]["shape"] == [32] and "sim_state" not in info

    policy = ScriptedPick()
    monkeypatch.setattr(collect_module, "make_env", lambda *a, **k: setattr(
        policy, "env", make_env(*a, **k)) or policy.env)
    collect("pick", tmp_path / "old", 2, policy, seed=1, resume=True, progress=False)
    demos = load_robot_dataset(tmp_path / "old")
    assert len(demos) == 2 and demos.states[1].shape == (50, 32)
    fresh = tmp_path / "new"
    collect("pick", fresh, 2, policy, seed=1, progress=False)
    new = load_robot_dataset(fresh)
    for a, b in zip(demos.states, new.states, strict=True):
        np.testing.assert_array_equal(a, b)  # both layouts give the same s
