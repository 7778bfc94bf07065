"""A task added from outside ndp-il: one plugin module, its entry point and its expert.

The toy task (a MuJoCo point mass that reaches a goal on a plane) is written into a temporary
folder as a module plus the ``*.dist-info`` of an installed distribution declaring it in the
``ndp_il.tasks`` entry-point group. Nothing in ndp-il is edited: expert training, collect,
train, eval and report (whose steps run in subprocesses) all have to find it.
"""

import json
import os
import textwrap

import numpy as np
import pytest

from ndp_il.cli import main
from ndp_il.core.errors import NdpError
from ndp_il.envs import registry

TOY_MODULE = textwrap.dedent('''
    """Toy reach: a point mass on a plane, driven by position servos, reaches a goal."""
    from pathlib import Path

    import gymnasium as gym
    import mujoco
    import numpy as np

    from ndp_il.envs.registry import DMPState, TaskSpec

    XML = """
    <mujoco model="toy_reach">
      <option timestep="0.01"/>
      <worldbody>
        <light pos="0 0 2"/>
        <camera name="top" pos="0 0 1.6" xyaxes="1 0 0 0 1 0"/>
        <geom type="plane" size="1 1 0.1" rgba="0.8 0.8 0.8 1"/>
        <body name="point" pos="0 0 0.04">
          <joint name="x" type="slide" axis="1 0 0" damping="1"/>
          <joint name="y" type="slide" axis="0 1 0" damping="1"/>
          <geom type="sphere" size="0.04" mass="0.1" rgba="0.2 0.3 0.9 1"/>
        </body>
        <site name="goal" pos="0 0 0.04" size="0.03" rgba="0.1 0.8 0.1 1"/>
      </worldbody>
      <actuator>
        <position joint="x" kp="20"/>
        <position joint="y" kp="20"/>
      </actuator>
    </mujoco>
    """
    STEP = 0.05  # target metres per action unit
    STEPS = 20


    class ToyReachEnv(gym.Env):
        metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

        def __init__(self, seed=None, render_mode=None, noise_scale=1.0, max_steps=STEPS,
                     camera="top"):
            self.model = mujoco.MjModel.from_xml_string(XML)
            self.data = mujoco.MjData(self.model)
            self.render_mode, self.camera = render_mode, camera
            self.noise_scale, self.max_steps = noise_scale, max_steps
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (7,), np.float32)
            self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
            self._rng = np.random.default_rng(seed)
            self._renderer = None
            self.goal, self.target, self.t = np.zeros(2), np.zeros(2), 0

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            if seed is not None:
                self._rng = np.random.default_rng(seed)
            mujoco.mj_resetData(self.model, self.data)
            self.goal = self._rng.uniform(-0.3, 0.3, 2) * self.noise_scale
            self.model.site("goal").pos[:2] = self.goal
            self.target, self.t = np.zeros(2), 0
            mujoco.mj_forward(self.model, self.data)
            return self._obs(), {"is_success": False}

        def step(self, action):
            a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
            self.target = self.target + STEP * a[:2]
            self.data.ctrl[:] = self.target
            for _ in range(5):
                mujoco.mj_step(self.model, self.data)
            self.t += 1
            distance = float(np.linalg.norm(self.data.qpos[:2] - self.goal))
            info = {"is_success": distance < 0.05}
            return self._obs(), -distance, False, self.t >= self.max_steps, info

        def _obs(self):
            return np.concatenate([self.target, self.data.qpos[:2], self.goal,
                                   [self.t / self.max_steps]]).astype(np.float32)

        def render(self):
            if self._renderer is None:
                self._renderer = mujoco.Renderer(self.model, 64, 64)
            self._renderer.update_scene(self.data, camera=self.camera)
            return self._renderer.render()

        def close(self):
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None


    def teacher(env, s):
        return np.r_[np.clip((s[4:6] - s[0:2]) / STEP, -1.0, 1.0), 0.0]


    SPEC = TaskSpec(
        name="toy", env_id="ndp_il_toy/Reach-v0", family="toy",
        make=lambda **kwargs: ToyReachEnv(**kwargs), max_steps=STEPS, control_hz=20.0,
        description="reach the green goal", obs_dim=7, act_dim=3,
        y=DMPState(y_start=0, n_delta=2, step=STEP, command_in_s=None),
        observation_names=("target_x", "target_y", "point_x", "point_y", "goal_x", "goal_y",
                           "time_fraction"),
        action_names=("target_step_x", "target_step_y", "command"),
        environment_index=(4, 5), success_at_any_step=False, default_k=4,
        teacher=lambda: teacher, warm_episodes=10, camera_option="camera",
        expert_dir=Path(__file__).parent / "toy-expert")
''')


def _install_plugin(folder, body=TOY_MODULE, value="ndp_il_toy_reach:SPEC"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "ndp_il_toy_reach.py").write_text(body)
    info = folder / "ndp_il_toy_reach-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ndp-il-toy-reach\n"
                                   "Version: 0.1\n")
    (info / "entry_points.txt").write_text(f"[ndp_il.tasks]\ntoy = {value}\n")


@pytest.fixture
def toy_plugin(tmp_path, monkeypatch):
    """The toy task's distribution on sys.path (here and in subprocesses)."""
    folder = tmp_path / "plugins"
    _install_plugin(folder)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (str(folder), os.environ.get("PYTHONPATH")) if p))
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    yield folder
    if "toy" in registry.TASK_SPECS:
        registry.unregister_task("toy")
    import sys

    sys.modules.pop("ndp_il_toy_reach", None)


def test_a_plugin_task_is_found_by_name_and_listed_after_the_paper_tasks(toy_plugin):
    spec = registry.task_spec("toy")
    assert spec.family == "toy" and spec.default_k == 4
    assert registry.task_names() == (*registry.TASKS, "toy")
    env = registry.make_env("toy", seed=3)
    s, _ = env.reset(seed=3)
    assert s.shape == (7,)
    env.close()


def test_a_broken_plugin_is_one_line_naming_it(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "broken"
    _install_plugin(folder, body="raise RuntimeError('no such robot')\n")
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    with pytest.raises(NdpError, match=r"task plugin 'toy' \(ndp_il_toy_reach:SPEC\) failed "
                                       r"to load: RuntimeError: no such robot"):
        registry.task_spec("toy")
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    assert main(["collect", "--help"]) == 2  # the parser lists the tasks: one line, no trace
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ndp-il: error: task plugin 'toy'"), lines
    import sys

    sys.modules.pop("ndp_il_toy_reach", None)


def test_a_spec_whose_names_do_not_fit_its_sizes_is_refused():
    spec = registry.task_spec("pick")
    import dataclasses

    with pytest.raises(NdpError, match="6 action names for act_dim 7"):
        dataclasses.replace(spec, name="bad", action_names=spec.action_names[:6])


@pytest.mark.slow
def test_expert_collect_train_eval_and_report_accept_a_plugin_task(toy_plugin, tmp_path):
    expert = toy_plugin / "toy-expert"  # where the spec says its expert lives
    assert main(["expert", "train", "--task", "toy", "--out", str(expert), "--steps", "2048",
                 "--n-envs", "1", "--warm-rounds", "2", "--eval-episodes", "0",
                 "--no-progress", "--seed", "0"]) == 0
    from ndp_il.envs.runner import evaluate_policy
    from ndp_il.evaluation.robots import DEFAULT_EVAL_SEED
    from ndp_il.experts import evaluate_expert, load_expert

    # warm-started from the spec's teacher (which reaches every goal), the expert reaches the
    # goal; standing still (the target at the origin) does not on these seeds
    trained = evaluate_expert(load_expert(expert), "toy", episodes=3, seed=DEFAULT_EVAL_SEED)
    still = evaluate_policy("toy", lambda s: np.zeros(3, np.float32), 3, DEFAULT_EVAL_SEED)
    assert trained["success_rate"] >= 2 / 3 and still["success_rate"] == 0.0, (trained, still)
    demos = tmp_path / "demos"
    assert main(["collect", "--task", "toy", "--episodes", "6", "--out", str(demos),
                 "--seed", "0"]) == 0
    info = json.loads((demos / "meta/info.json").read_text())
    assert info["robot_type"] == "toy" and info["total_episodes"] == 6
    assert info["features"]["observation.environment_state"]["names"] == ["goal_x", "goal_y"]
    ck = tmp_path / "ck"
    # plans every k steps (no ensembling, which would make plans of at least 5 steps)
    assert main(["train", "--model", "ndp", "--dataset", str(demos), "--out", str(ck),
                 "--epochs", "2", "--seed", "0", "--model-config", '{"ensemble": null}']) == 0
    config = json.loads((ck / "config.json").read_text())
    assert config["model_config"]["k"] == 4  # the spec's default replanning interval
    report = tmp_path / "eval.json"
    evaluate = ["eval", "--checkpoint", str(ck), "--episodes", "3", "--workers", "1"]
    assert main([*evaluate, "--out", str(report)]) == 0
    result = json.loads(report.read_text())
    assert result["task"] == "toy" and result["episodes"] == 3
    per_episode = result["per_episode"]
    assert [e["seed"] for e in per_episode] == [DEFAULT_EVAL_SEED + i for i in range(3)]
    assert all(e["steps"] == 20 for e in per_episode)  # the spec's max_steps: no early end
    assert result["success_rate"] == sum(e["success"] for e in per_episode) / 3
    assert result["mean_return"] == pytest.approx(np.mean([e["return"] for e in per_episode]))
    again = tmp_path / "eval-again.json"  # the same checkpoint and seeds: the same episodes
    assert main([*evaluate, "--out", str(again)]) == 0
    assert json.loads(again.read_text())["per_episode"] == per_episode
    grid = tmp_path / "grid"
    assert main(["report", "--grid", str(grid), "--tasks", "toy", "--models", "mlp", "ndp",
                 "--train-seeds", "0", "--demo-episodes", "4", "--episodes", "3",
                 "--epochs", "1", "--videos", "0", "--jobs", "2", "--no-progress"]) == 0
    table = (grid / "table1.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| toy |"))
    assert row.endswith("| - | - |")  # a task that is not in the paper has no paper figures
    assert "(n=1)" in row
