"""NDP as a LeRobot policy plugin (``--policy.type=ndp``): lerobot's own trainer trains it on a
collected and on a foreign dataset, ``from_pretrained`` loads it, it blends a plan per step
(or, without ensembling, replans every ``k`` steps) through ndp-il's NDP, ``ndp-il eval``
scores a LeRobot checkpoint, and ``lerobot-eval`` and ``ndp-il eval`` agree episode by
episode."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before lerobot is imported
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

pytestmark = pytest.mark.slow  # every test imports lerobot (~20 s here) or runs its programs

BIN = Path(sys.executable).parent
ENV = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl",
           OMP_NUM_THREADS="1")
EVAL_SEED = 1_000_000


def lerobot_train(dataset, out, steps=3, *options):
    run = subprocess.run(
        [str(BIN / "lerobot-train"), "--policy.type=ndp", "--dataset.repo_id=local/data",
         f"--dataset.root={dataset}", "--dataset.video_backend=pyav", "--policy.device=cpu",
         "--policy.push_to_hub=false", f"--steps={steps}", "--batch_size=16",
         "--num_workers=0", f"--save_freq={steps}", "--log_freq=1", f"--output_dir={out}",
         "--wandb.enable=false", "--seed=0", *options],
        env=ENV, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    losses = [float(part.split(":")[1]) for line in run.stderr.splitlines()
              for part in line.split() if part.startswith("loss:")]
    return out / "checkpoints" / "last" / "pretrained_model", losses


@pytest.fixture(scope="module")
def pick_policy(pick_demos, tmp_path_factory):
    """The plugin trained 3 steps by lerobot-train on the collected pick dataset."""
    folder, _ = lerobot_train(pick_demos, tmp_path_factory.mktemp("lerobot") / "pick")
    return folder


def test_lerobot_train_trains_the_plugin_on_a_foreign_dataset_and_it_loads_and_acts(
        foreign_reach, tmp_path):
    folder, losses = lerobot_train(foreign_reach, tmp_path / "reach", 60, "--policy.k=4")
    assert len(losses) == 60 and sum(losses[-10:]) < sum(losses[:10]), losses
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json",
                 "policy_postprocessor.json"):
        assert (folder / name).is_file(), name
    saved = json.loads((folder / "config.json").read_text())
    assert saved["type"] == "ndp" and saved["y"] == "action" and saved["task"] is None
    assert saved["normalization_mapping"]["ACTION"] == "MEAN_STD"

    from ndp_il.lerobot.modeling_ndp import NDPPolicy
    from ndp_il.models.ndp_policy import NDPPolicy as RobotNDP

    policy = NDPPolicy.from_pretrained(str(folder))
    assert isinstance(policy.model, RobotNDP)  # ndp-il's NDP, not a second copy
    batch = {"observation.state": torch.zeros(2, 3), "observation.environment_state":
             torch.ones(2, 3)}
    policy.reset()
    actions = [policy.select_action(batch) for _ in range(9)]
    assert actions[0].shape == (2, 3) and all(torch.isfinite(a).all() for a in actions)
    # by default a plan every step through LeRobot's select_action, the last k = 4 blended
    made, plan = [], policy.model.predict_chunk
    policy.model.predict_chunk = lambda inputs: made.append(1) or plan(inputs)
    policy.reset()
    for _ in range(9):
        policy.select_action(batch)
    assert len(made) == 9 and len(policy.model._plans) == 4 and not policy.model._queue
    # without ensembling (--policy.ensemble=null) one DMP plan per k = 4 steps: the queue
    # refills at steps 0, 4 and 8 only
    policy.model.ensemble = None
    replans = []
    policy.reset()
    for _ in range(9):
        replans.append(not policy.model._queue)
        policy.select_action(batch)
    assert replans == [True, False, False, False, True, False, False, False, True]
    assert len(made) == 9 + 3
    chunk = policy.predict_action_chunk(batch)
    assert chunk.shape == (2, 4, 3)


def test_the_plugin_on_a_collected_dataset_uses_the_tasks_y_and_ndp_il_eval_scores_it(
        pick_policy, tmp_path):
    saved = json.loads((pick_policy / "config.json").read_text())
    assert saved["y"] == "task" and saved["task"] == "pick"
    assert saved["normalization_mapping"]["STATE"] == "IDENTITY"
    run = subprocess.run([sys.executable, "-m", "ndp_il.cli", "eval", "--checkpoint",
                          str(pick_policy), "--task", "pick", "--episodes", "2", "--workers",
                          "1", "--out", str(tmp_path / "eval.json")],
                         env=ENV, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["model"] == "lerobot:ndp" and report["task"] == "pick"
    assert len(report["per_episode"]) == 2 and report["seed_overlap_checked"]
    no_task = subprocess.run([sys.executable, "-m", "ndp_il.cli", "eval", "--checkpoint",
                              str(pick_policy), "--episodes", "2"],
                             env=ENV, capture_output=True, text=True)
    assert no_task.returncode != 0 and "name the task to evaluate it in (--task)" in \
        no_task.stderr and "Traceback" not in no_task.stderr
    other = subprocess.run([sys.executable, "-m", "ndp_il.cli", "eval", "--checkpoint",
                            str(pick_policy), "--task", "push", "--episodes", "2"],
                           env=ENV, capture_output=True, text=True)
    assert other.returncode != 0 and "features do not match push" in other.stderr
    assert len(other.stderr.strip().splitlines()) <= 2  # the announce line and the error
    moved = tmp_path / "moved"  # its dataset gone: the warning says so (not "no seeds")
    shutil.copytree(pick_policy, moved)
    train = json.loads((moved / "train_config.json").read_text())
    train["dataset"]["root"] = str(tmp_path / "gone")
    (moved / "train_config.json").write_text(json.dumps(train))
    warned = subprocess.run([sys.executable, "-m", "ndp_il.cli", "eval", "--checkpoint",
                             str(moved), "--task", "pick", "--episodes", "1", "--workers", "1"],
                            env=ENV, capture_output=True, text=True)
    assert warned.returncode == 0, warned.stderr[-3000:]
    assert f"was trained on {tmp_path / 'gone'}, which is not there, so evaluation seeds" \
        in warned.stderr


def test_lerobot_eval_and_ndp_il_eval_agree_episode_by_episode(pick_policy, tmp_path):
    episodes = 3
    out = tmp_path / "lerobot_eval"
    run = subprocess.run(
        [str(BIN / "lerobot-eval"), f"--policy.path={pick_policy}", "--policy.device=cpu",
         "--env.type=ndp_il", "--env.task=pick", f"--eval.n_episodes={episodes}",
         "--eval.batch_size=1", f"--seed={EVAL_SEED}", f"--output_dir={out}"],
        env=ENV, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    theirs = next(iter(info["per_task"]))["metrics"] if "per_task" in info else None
    if theirs is None:  # lerobot 0.4.4: {"per_group": ..., "<suite>": {task id: metrics}}
        suite = next(v for k, v in info.items() if k not in ("overall", "per_group"))
        theirs = next(iter(suite.values()))
    from ndp_il.lerobot.evaluate import evaluate_lerobot_policy

    assert len(theirs["successes"]) == episodes
    ours = evaluate_lerobot_policy(pick_policy, task="pick", episodes=episodes, seed=EVAL_SEED,
                                   workers=1, progress=False)
    assert [bool(s) for s in theirs["successes"]] == \
        [bool(e["success"]) for e in ours["per_episode"]]
    assert theirs["sum_rewards"] == pytest.approx(
        [e["return"] for e in ours["per_episode"]], rel=1e-4, abs=1e-4)


def test_the_plugin_refuses_a_task_y_on_data_of_no_task(foreign_reach, tmp_path):
    run = subprocess.run(
        [str(BIN / "lerobot-train"), "--policy.type=ndp", "--policy.y=task",
         "--dataset.repo_id=local/data", f"--dataset.root={foreign_reach}",
         "--policy.device=cpu", "--policy.push_to_hub=false", "--steps=1", "--batch_size=4",
         "--num_workers=0", f"--output_dir={tmp_path / 'out'}", "--wandb.enable=false"],
        env=ENV, capture_output=True, text=True)
    assert run.returncode == 2
    assert "y=task needs a dataset of one of the tasks" in run.stderr.splitlines()[-1]
    assert "Traceback" not in run.stderr


def test_lerobot_train_of_the_plugin_on_a_dataset_without_action_is_one_line(tmp_path):
    from conftest import reach_episodes, write_lerobot_dataset

    data = write_lerobot_dataset(tmp_path / "no_action",
                                 [{"state": e["state"]} for e in reach_episodes(2, 5)])
    run = subprocess.run(
        [str(BIN / "lerobot-train"), "--policy.type=ndp", "--dataset.repo_id=local/data",
         f"--dataset.root={data}", "--policy.device=cpu", "--policy.push_to_hub=false",
         "--steps=1", "--batch_size=4", "--num_workers=0",
         f"--output_dir={tmp_path / 'out'}", "--wandb.enable=false"],
        env=ENV, capture_output=True, text=True)
    assert run.returncode == 2, run.stderr[-2000:]
    assert "NDP needs action among the output features" in run.stderr.splitlines()[-1]
    assert "Traceback" not in run.stderr


@pytest.fixture(scope="module")
def tiny_lerobot_policy(tmp_path_factory):
    """An untrained NDP plugin policy for Pick, saved as lerobot-train saves one."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    from ndp_il.envs.registry import task_spec
    from ndp_il.lerobot.configuration_ndp import NDPConfig
    from ndp_il.lerobot.modeling_ndp import NDPPolicy
    from ndp_il.lerobot.processor_ndp import make_ndp_pre_post_processors

    spec = task_spec("pick")
    config = NDPConfig(
        device="cpu", hidden=8, layers=1, push_to_hub=False,
        input_features={
            "observation.state": PolicyFeature(FeatureType.STATE, (len(spec.robot_index),)),
            "observation.environment_state": PolicyFeature(
                FeatureType.ENV, (len(spec.environment_index),))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (spec.act_dim,))})
    stats = {key: {"mean": torch.zeros(f.shape), "std": torch.ones(f.shape)}
             for key, f in {**config.input_features, **config.output_features}.items()}
    folder = tmp_path_factory.mktemp("lerobot_tiny") / "pretrained_model"
    NDPPolicy(config).save_pretrained(folder)
    for processor in make_ndp_pre_post_processors(config, stats):
        processor.save_pretrained(folder)
    return folder


def _damaged(folder, to, change=None, truncate=False):
    import shutil

    shutil.copytree(folder, to)
    if change is not None:
        config = json.loads((to / "config.json").read_text())
        change(config)
        (to / "config.json").write_text(json.dumps(config))
    if truncate:
        weights = (to / "model.safetensors").read_bytes()
        (to / "model.safetensors").write_bytes(weights[:len(weights) // 2])
    return to


@pytest.mark.parametrize("damage,fragment", [
    ({"change": lambda c: c.update(type="nosuch")}, "Couldn't find a choice class for 'nosuch'"),
    ({"change": lambda c: c.update(bogus=1)}, "`bogus` are not valid for NDPConfig"),
    ({"change": lambda c: c.update(type="act")}, "are not valid for ACTConfig"),
    ({"truncate": True}, "SafetensorError"),
])
def test_a_damaged_pretrained_model_is_one_line_before_any_episode(
        tiny_lerobot_policy, tmp_path, capsys, damage, fragment):
    from ndp_il.cli import main

    folder = _damaged(tiny_lerobot_policy, tmp_path / "pretrained_model", **damage)
    code = main(["eval", "--checkpoint", str(folder), "--task", "pick", "--episodes", "2",
                 "--workers", "2"])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, err
    assert "does not load as a LeRobot policy" in lines[0] and fragment in lines[0], lines[0]
    assert "%|" not in err and "Traceback" not in err  # before the progress bar and workers


def test_an_intact_pretrained_model_passes_the_parents_check_and_a_misfit_does_not(
        tiny_lerobot_policy):
    from ndp_il.core.errors import NdpError
    from ndp_il.lerobot.evaluate import check_lerobot_policy

    check_lerobot_policy(tiny_lerobot_policy, "pick")  # loads and fits: no error
    with pytest.raises(NdpError, match="the policy's features do not match push"):
        check_lerobot_policy(tiny_lerobot_policy, "push")
