"""ndp-il's tasks as ``lerobot-eval``'s ``--env.type=ndp_il`` (ndp_il/lerobot/env.py).

Through lerobot's own code: the registered config and its features against a collected
dataset, lerobot's ``make_env`` against ndp-il's env (seeds, the split of ``s``), lerobot's
``rollout`` reading the task's success rule, lerobot's ``eval_policy`` seeding episode ``j``
with ``S + j``, and ``lerobot-eval`` itself run as a program (an episode run, an unknown task).
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before lerobot is imported
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from ndp_il.core.errors import NdpError  # noqa: E402
from ndp_il.envs.registry import make_camera_env, make_env, scripted_teacher, task_spec  # noqa: E402
from ndp_il.envs.rollout import run_episode  # noqa: E402

pytestmark = pytest.mark.slow  # every test imports lerobot (~20 s here) or runs lerobot-eval

LEROBOT_EVAL = Path(sys.executable).parent / "lerobot-eval"
PROGRAM_ENV = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl",
                   OMP_NUM_THREADS="1")
DATASET_KEYS = ("observation.state", "observation.environment_state", "action")


def config(**kwargs):
    """``--env.type=ndp_il``'s config class, looked up the way lerobot's CLI does."""
    import lerobot_policy_ndp  # noqa: F401  (what register_third_party_plugins imports)
    from lerobot.envs.configs import EnvConfig

    return EnvConfig.get_choice_class("ndp_il")(**kwargs)


def vector_env(n_envs, **kwargs):
    """lerobot's ``make_env`` of the config: the one vector env of the ``ndp_il`` suite."""
    from lerobot.envs.factory import make_env as lerobot_make_env

    envs = lerobot_make_env(config(**kwargs), n_envs=n_envs)
    assert list(envs) == ["ndp_il"] and list(envs["ndp_il"]) == [0]
    return envs["ndp_il"][0]


def split(task, s):
    """``s`` as our datasets store it: (robot entries, object and goal entries)."""
    spec = task_spec(task)
    return s[list(spec.robot_index)], s[list(spec.environment_index)]


class ReplayPolicy:
    """Plays fixed action sequences, one per vector env, as a lerobot policy would."""

    def __init__(self, actions):
        self.actions = np.stack(actions, axis=0)  # (B, T, act)
        self.step = 0

    def reset(self):
        self.step = 0

    def select_action(self, observation):
        import torch

        a = self.actions[:, min(self.step, self.actions.shape[1] - 1)]
        self.step += 1
        return torch.from_numpy(a)


def lerobot_rollout(vec, policy, seeds):
    """lerobot-eval's ``rollout`` with identity processors; per env: its episode success as
    ``eval_policy`` reduces it, and the observations it saw."""
    import torch
    from lerobot.scripts.lerobot_eval import rollout

    class Module(torch.nn.Module):
        def reset(self):
            policy.reset()

        def select_action(self, observation):
            return policy.select_action(observation)

    def same(x):
        return x

    data = rollout(vec, Module(), same, same, same, same, seeds=seeds, return_observations=True)
    done_at = torch.argmax(data["done"].to(int), dim=1)
    steps = torch.arange(data["done"].shape[1])
    mask = steps[None, :] <= (done_at[:, None] + 1)  # eval_policy's mask
    return (data["success"] & mask).any(dim=1).tolist(), data["observation"]


@pytest.fixture(scope="module")
def act_policy(pick_demos, tmp_path_factory):
    """A small ACT policy on Pick's state inputs, saved as lerobot-train saves a checkpoint
    (config, weights and the pre/post processors), normalised by the ``pick_demos`` stats."""
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    info = json.loads((pick_demos / "meta" / "info.json").read_text())
    features = dataset_to_policy_features({k: info["features"][k] for k in DATASET_KEYS})
    stored = json.loads((pick_demos / "meta" / "stats.json").read_text())
    stats = {k: {name: torch.tensor(stored[k][name], dtype=torch.float32)
                 for name in ("mean", "std", "min", "max")} for k in DATASET_KEYS}
    cfg = ACTConfig(
        input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION},
        output_features={"action": features["action"]}, device="cpu", push_to_hub=False,
        pretrained_backbone_weights=None, dim_model=16, n_heads=2, dim_feedforward=32,
        n_encoder_layers=1, n_decoder_layers=1, latent_dim=4, use_vae=False, chunk_size=5,
        n_action_steps=5)
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("act") / "pretrained_model"
    ACTPolicy(cfg).save_pretrained(folder)
    for pipeline in make_pre_post_processors(cfg, dataset_stats=stats):
        pipeline.save_pretrained(folder)
    return folder


def test_the_env_type_declares_the_features_collect_writes(pick_demos):
    from lerobot.envs.utils import env_to_policy_features

    info = json.loads((pick_demos / "meta" / "info.json").read_text())
    collected = {k: tuple(info["features"][k]["shape"]) for k in DATASET_KEYS}
    pick = config(task="pick")
    assert {k: tuple(f.shape) for k, f in env_to_policy_features(pick).items()} == collected
    assert (pick.fps, pick.episode_length) == (info["fps"], 50)
    push, spec = config(task="push"), task_spec("push")
    assert {k: (f.type.name, tuple(f.shape)) for k, f in env_to_policy_features(push).items()} \
        == {"observation.state": ("STATE", (len(spec.robot_index),)),
            "observation.environment_state": ("ENV", (len(spec.environment_index),)),
            "action": ("ACTION", (spec.act_dim,))}
    assert (push.fps, push.episode_length) == (80, 500)
    # a camera adds observation.images.<camera> at the resolution collect --video records
    env, _ = make_camera_env("pick", 0, "front")
    env.reset(seed=0)
    frame = env.render().shape
    env.close()
    with_camera = env_to_policy_features(config(task="pick", camera="front"))
    assert with_camera["observation.images.front"].type.name == "VISUAL"
    assert tuple(with_camera["observation.images.front"].shape) == (3, *frame[:2]) == (3, 240, 320)
    assert config(task="pick", camera="").camera is None  # "" is state only


@pytest.mark.parametrize("given, named", [
    (dict(task="nope"), "throw, pick, push, soccer, faucet"),
    (dict(task="pick", camera="nowhere"), "side"),
    (dict(task="pick", episode_length=51), "1 to 50"),
    (dict(task="push", fps=30), "80"),
    (dict(task="pick", noise_scale=-1.0), ">= 0"),
])
def test_bad_settings_are_one_line_errors(given, named):
    with pytest.raises(NdpError) as err:
        config(**given)
    assert "\n" not in str(err.value) and named in str(err.value)


@pytest.mark.parametrize("task", ["pick", "push"])
def test_make_env_resets_as_ndp_il_does(task):
    ours = make_env(task)
    vec = vector_env(2, task=task)
    seeds = [11, 12]
    observation, _ = vec.reset(seed=seeds)
    for i, seed in enumerate(seeds):
        robot, environment = split(task, ours.reset(seed=seed)[0])
        np.testing.assert_array_equal(observation["agent_pos"][i], robot)
        np.testing.assert_array_equal(observation["environment_state"][i], environment)
    assert observation["agent_pos"].dtype == np.float32 and "pixels" not in observation
    assert vec.call("_max_episode_steps") == (task_spec(task).max_steps,) * 2
    assert vec.call("task_description") == (task_spec(task).description,) * 2
    vec.close()


def test_the_camera_frame_is_the_one_collect_records():
    vec = vector_env(1, task="pick", camera="side", episode_length=3)
    observation, _ = vec.reset(seed=[5])
    env, _ = make_camera_env("pick", 5, "side")
    env.reset(seed=5)
    np.testing.assert_array_equal(observation["pixels"]["side"][0], env.render())
    assert observation["pixels"]["side"].dtype == np.uint8
    env.close()
    vec.close()


def test_lerobot_reads_the_tasks_success_rules():
    # Pick is judged at its last step: the scripted teacher's episode, and the same actions
    # with the fingers opened for the last 10 steps (the cube is held, then dropped)
    ours, teacher, spec = make_env("pick"), scripted_teacher("pick"), task_spec("pick")
    held = run_episode(ours, lambda s: teacher(ours, s), 21, success_at_any_step=False)
    dropped_actions = np.array(held.actions)
    dropped_actions[-10:, 6] = -1.0
    replay = iter(dropped_actions)
    dropped = run_episode(ours, lambda s: next(replay), 21, success_at_any_step=False)
    assert held.success and any(dropped.successes) and not dropped.success
    vec = vector_env(2, task="pick")
    successes, observations = lerobot_rollout(
        vec, ReplayPolicy([np.array(held.actions), dropped_actions]), seeds=[21, 21])
    assert successes == [True, False]
    for i, episode in enumerate([held, dropped]):  # the same actions give the same states
        states = np.array(episode.states)
        np.testing.assert_array_equal(observations["observation.state"][i, :spec.max_steps],
                                      states[:, list(spec.robot_index)])
    vec.close()
    # Push counts a success at any step: the scripted episode succeeds, then loses it
    ours, teacher = make_env("push"), scripted_teacher("push")
    pushed = run_episode(ours, lambda s: teacher(ours, s), 0, success_at_any_step=True,
                         max_steps=240)
    assert pushed.success and not pushed.successes[-1]
    vec = vector_env(1, task="push", episode_length=240)
    successes, _ = lerobot_rollout(vec, ReplayPolicy([np.array(pushed.actions)]), seeds=[0])
    assert successes == [True]
    vec.close()


def test_lerobot_eval_seeds_episode_j_with_seed_plus_j(act_policy):
    """eval_main's own steps (make_env, make_policy, the saved processors, eval_policy) with
    4 episodes in batches of 2: episode j starts from ndp-il's reset(seed=S + j)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    env_cfg = config(task="pick", episode_length=3)
    policy_cfg = PreTrainedConfig.from_pretrained(act_policy)
    policy_cfg.pretrained_path = act_policy
    policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg)
    pre, post = make_pre_post_processors(policy_cfg, pretrained_path=str(act_policy))
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
    vec = vector_env(2, task="pick", episode_length=3)
    info = eval_policy(vec, policy, env_pre, env_post, pre, post, n_episodes=4,
                       start_seed=100, return_episode_data=True)
    vec.close()
    assert [e["seed"] for e in info["per_episode"]] == [100, 101, 102, 103]
    episodes = info["episodes"]
    ours = make_env("pick")
    for j in range(4):
        first = np.flatnonzero(episodes["episode_index"].numpy() == j)[0]
        robot, environment = split("pick", ours.reset(seed=100 + j)[0])
        np.testing.assert_array_equal(episodes["observation.state"][first].numpy(), robot)
        np.testing.assert_array_equal(
            episodes["observation.environment_state"][first].numpy(), environment)


def test_lerobot_eval_runs_two_pick_episodes(act_policy, tmp_path):
    out = tmp_path / "eval"
    run = subprocess.run([
        str(LEROBOT_EVAL), f"--policy.path={act_policy}", "--policy.device=cpu",
        "--env.type=ndp_il", "--env.task=pick", "--env.episode_length=5",
        "--eval.n_episodes=2", "--eval.batch_size=2", "--seed=7", f"--output_dir={out}",
    ], env=PROGRAM_ENV, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    [task] = info["per_task"]
    assert task["task_group"] == "ndp_il"
    successes = task["metrics"]["successes"]
    assert len(successes) == 2 and all(isinstance(s, bool) for s in successes)
    assert len(task["metrics"]["sum_rewards"]) == 2


def test_an_unknown_task_is_one_line_from_lerobot_eval(tmp_path):
    run = subprocess.run([
        str(LEROBOT_EVAL), "--env.type=ndp_il", "--env.task=nope", "--policy.device=cpu",
        f"--output_dir={tmp_path / 'eval'}",
    ], env=PROGRAM_ENV, capture_output=True, text=True, timeout=300)
    message = ("lerobot-eval: error: unknown --env.task 'nope' for --env.type=ndp_il; choose "
               "from throw, pick, push, soccer, faucet")
    lines = run.stderr.splitlines()
    assert run.returncode == 2 and lines[-1] == message, run.stderr[-3000:]
    # the rest is lerobot's own log (the plugin import), no traceback
    assert all(line.startswith(("INFO ", "WARNING ")) for line in lines[:-1]), run.stderr


def test_a_policy_of_another_task_is_one_line_from_lerobot_eval(act_policy, tmp_path):
    """Refused when the env's config is made, before any env, renderer or policy (no torch
    shape error, no EGL errors at exit)."""
    run = subprocess.run([
        str(LEROBOT_EVAL), f"--policy.path={act_policy}", "--policy.device=cpu",
        "--env.type=ndp_il", "--env.task=throw", "--env.episode_length=5",
        "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}",
    ], env=PROGRAM_ENV, capture_output=True, text=True, timeout=300)
    lines = run.stderr.splitlines()
    assert run.returncode == 2, run.stderr
    assert lines[-1].startswith("lerobot-eval: error: the policy's features do not match "
                                "throw ("), run.stderr
    assert "Traceback" not in run.stderr and "EGL" not in run.stderr
    assert not (tmp_path / "eval").exists()


@pytest.mark.parametrize("camera", [None, "side"])
def test_lerobot_eval_refuses_a_camera_policy_without_its_camera(act_policy, tmp_path,
                                                                 monkeypatch, camera):
    from ndp_il.core.errors import NdpError, as_lerobot_flag, message
    from ndp_il.lerobot.env import NdpIlEnvConfig

    folder = tmp_path / "camera_policy"  # the ACT policy as if trained with a camera
    shutil.copytree(act_policy, folder)
    config = json.loads((folder / "config.json").read_text())
    config["input_features"]["observation.images.front"] = {"type": "VISUAL",
                                                            "shape": [3, 240, 320]}
    (folder / "config.json").write_text(json.dumps(config))
    monkeypatch.setattr(sys, "argv", ["lerobot-eval", f"--policy.path={folder}",
                                      "--env.type=ndp_il"])
    expected = (f"the policy at {folder} reads camera 'front': pass --env.camera=front"
                if camera is None else
                f"the policy at {folder} reads camera 'front', not --env.camera 'side'")
    with pytest.raises(NdpError) as caught:
        NdpIlEnvConfig(task="pick", camera=camera)
    assert message(caught.value, as_lerobot_flag) == expected  # lerobot-eval's one line
    assert "--" not in str(caught.value)  # in Python, the config's field: env.camera
    assert NdpIlEnvConfig(task="pick", camera="front").camera == "front"  # its camera: fine
    monkeypatch.setattr(sys, "argv", ["lerobot-train", f"--policy.path={folder}"])
    assert NdpIlEnvConfig(task="pick").camera is None  # only lerobot-eval checks the path
