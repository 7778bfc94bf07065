"""Robot behaviour cloning: the mlp / ndp / cnn-dmp policies on tiny collected datasets."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ndp_il.cli import main
from ndp_il.core.errors import NdpError
from ndp_il.training.checkpoint import load_model
from ndp_il.training.loop import TrainConfig, train

POLICIES = ("mlp", "ndp", "cnn-dmp")
TINY = TrainConfig(epochs=4, batch_size=50, eval_every=1, lr=3e-3)


@pytest.fixture(scope="session")
def pick_checkpoints(pick_demos, tmp_path_factory):
    """One 4-epoch checkpoint per robot policy."""
    folder = tmp_path_factory.mktemp("robot_checkpoints")
    paths = {}
    for name in POLICIES:
        paths[name] = folder / name
        train(name, pick_demos, paths[name], TINY, {"k": 5} if name == "ndp" else None,
              progress=False)
    return paths


def one_line_error(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.replace("\r", "\n")
    return code, [line for line in err.splitlines() if line.strip() and "%|" not in line]


@pytest.mark.slow
@pytest.mark.parametrize("name", POLICIES)
def test_training_lowers_the_loss(pick_checkpoints, name):
    metrics = [json.loads(line) for line in
               (pick_checkpoints[name] / "metrics.jsonl").read_text().splitlines()]
    assert len(metrics) == 4
    assert metrics[-1]["train_loss"] < 0.85 * metrics[0]["train_loss"]
    assert "val_loss" in metrics[-1]
    config = json.loads((pick_checkpoints[name] / "config.json").read_text())
    assert config["kind"] == "robot" and config["task"] == "pick"
    assert config["demo_seeds"] == [0, 6]


@pytest.mark.slow
@pytest.mark.parametrize("name", POLICIES)
def test_resume_is_exact(pick_demos, pick_checkpoints, tmp_path, name):
    model_config = {"k": 5} if name == "ndp" else None
    out = tmp_path / name
    train(name, pick_demos, out, TrainConfig(**{**TINY.to_dict(), "epochs": 2}), model_config,
          progress=False)
    train(name, pick_demos, out, TINY, None, resume=True, progress=False)
    straight = [json.loads(x)["train_loss"] for x in
                (pick_checkpoints[name] / "metrics.jsonl").read_text().splitlines()]
    resumed = [json.loads(x)["train_loss"] for x in
               (out / "metrics.jsonl").read_text().splitlines()]
    assert resumed == straight
    a, _, _ = load_model(out)
    b, _, _ = load_model(pick_checkpoints[name])
    for key, value in a.state_dict().items():
        assert torch.equal(value, b.state_dict()[key]), key


@pytest.mark.parametrize("name", POLICIES)
def test_select_action_after_reset_is_deterministic(pick_demos, pick_checkpoints, name):
    from ndp_il.data.robot_dataset import load_robot_dataset

    policy, _, _ = load_model(pick_checkpoints[name])
    states = torch.tensor(load_robot_dataset(pick_demos).states[0][:12])
    runs = []
    for _ in range(2):
        policy.reset()
        runs.append(torch.stack([policy.select_action({"state": s[None]})[0]
                                 for s in states]))
    assert torch.equal(runs[0], runs[1])
    assert runs[0].abs().max() <= 1.0


@pytest.mark.parametrize("name", POLICIES)
def test_the_jaco_finger_command_is_sent_open_or_closed(pick_demos, pick_checkpoints, name):
    from ndp_il.data.robot_dataset import load_robot_dataset
    from ndp_il.envs.registry import task_spec

    policy, _, _ = load_model(pick_checkpoints[name])
    states = torch.tensor(load_robot_dataset(pick_demos).states[0])

    def commands():
        policy.reset()
        return torch.stack([policy.select_action({"state": s[None]})[0, 6]
                            for s in states])

    assert policy.binary_command  # gripper "auto" on a Jaco task
    assert set(commands().tolist()) <= {-1.0, 1.0}
    policy.binary_command = False  # what gripper="continuous" sends: the regressed command
    raw = commands()
    assert ((raw.abs() < 1.0) & (raw.abs() > 0)).any()
    assert not task_spec("push").binary_command  # Meta-World's gripper effort stays continuous


def test_gripper_continuous_is_kept_in_the_checkpoint(pick_demos, tmp_path):
    train("mlp", pick_demos, tmp_path / "ck", TrainConfig(epochs=1, batch_size=50),
          {"gripper": "continuous"}, progress=False)
    policy, _, _ = load_model(tmp_path / "ck")
    assert policy.config.gripper == "continuous" and not policy.binary_command


@pytest.mark.slow
@pytest.mark.parametrize("name", POLICIES)
def test_evaluation_is_the_same_for_one_and_two_workers(pick_checkpoints, name):
    from ndp_il.evaluation.robots import evaluate_robot_checkpoint

    reports = [evaluate_robot_checkpoint(pick_checkpoints[name], episodes=4, seed=1000,
                                         workers=w, progress=False) for w in (1, 2)]
    assert reports[0]["per_episode"] == reports[1]["per_episode"]
    assert [e["seed"] for e in reports[0]["per_episode"]] == [1000, 1001, 1002, 1003]
    assert reports[1]["workers"] == 2


@pytest.fixture(scope="module")
def queued_ndp(pick_demos, tmp_path_factory):
    """An NDP trained without temporal ensembling: it plays each plan for k steps."""
    folder = tmp_path_factory.mktemp("queued_ndp") / "ndp"
    train("ndp", pick_demos, folder, TINY, {"k": 5, "ensemble": None}, progress=False)
    return folder


def test_ndp_chunk_is_the_dmp_through_the_inverse_controller(queued_ndp):
    from ndp_il.dmp import step_rollout

    policy, _, _ = load_model(queued_ndp)
    assert policy.ensemble is None
    gen = torch.Generator().manual_seed(0)
    state = policy.obs_mean + policy.obs_std * torch.randn(3, 32, generator=gen)
    previous = torch.rand(3, 7, generator=gen) * 2 - 1
    chunk = policy.predict_chunk({"state": state, "previous_action": previous})
    assert chunk.shape == (3, 5, 7)
    # by hand: y in action units, the Euler reference loop, then the controller
    u0 = torch.cat([state[:, 18:24] / 0.1, state[:, 24:25]], 1)
    du = torch.cat([previous[:, :6], torch.zeros(3, 1)], 1)
    g, w, _ = policy.dmp_parameters({"state": state}, u0)
    path = step_rollout(w.double(), g.double(), u0.double(), (du * 5).double(), m=35, k=5,
                        method="reference", scale_forcing=False).y
    steps = torch.diff(torch.cat([u0.double()[:, None, :6], path[..., :6]], 1), dim=1)
    expected = torch.cat([steps, path[..., 6:]], -1)
    torch.testing.assert_close(chunk.double(), expected, rtol=1e-4, atol=1e-4)
    # without ensembling (the default blends a plan per step: test_ndp_design_options.py),
    # after reset (previous action 0) the queue plays the chunk, clipped, for k steps
    policy.reset()
    first = [policy.select_action({"state": state[:1]}) for _ in range(5)]
    plan = policy.predict_chunk({"state": state[:1],
                                 "previous_action": torch.zeros(1, 7)})[0].clamp(-1, 1)
    torch.testing.assert_close(torch.cat(first), plan)
    assert policy._queue == []
    # then replans from the last action it took
    sixth = policy.select_action({"state": state[:1]})
    replan = policy.predict_chunk({"state": state[:1], "previous_action": first[-1]})
    torch.testing.assert_close(sixth[0], replan[0, 0].clamp(-1, 1))


def test_dmp_state_matches_the_jaco_env():
    from ndp_il.envs.registry import make_env, task_spec

    spec = task_spec("pick")
    env = make_env("pick", seed=0)
    s, _ = env.reset(seed=0)
    action = np.array([0.3, -0.2, 0.1, 0.0, 0.25, -0.1, 0.6], dtype=np.float32)
    s_next, *_ = env.step(action)
    u0, _ = spec.y.start(torch.from_numpy(s)[None], torch.zeros(1, 7))
    u1, du1 = spec.y.start(torch.from_numpy(s_next)[None], torch.from_numpy(action)[None])
    torch.testing.assert_close(spec.y.actions(u0, u1[:, None])[0, 0],
                               torch.from_numpy(action), atol=1e-4, rtol=0)
    torch.testing.assert_close(du1[0, :6], torch.from_numpy(action[:6]))
    actions = torch.rand(2, 9, 7) * 2 - 1
    start = torch.randn(2, 7)
    torch.testing.assert_close(spec.y.actions(start, spec.y.path(start, actions)), actions)
    env.close()


def test_policy_capacity_is_roughly_the_same(pick_checkpoints):
    counts = {n: json.loads((pick_checkpoints[n] / "config.json").read_text())["parameters"]
              for n in POLICIES}
    assert 0.8 < counts["ndp"] / counts["mlp"] < 1.25


@pytest.mark.parametrize("model,dataset,fragment", [
    ("cnn", "robot", "model 'cnn' with image inputs needs a dataset with a camera stream"),
    ("mlp", "digits", "model 'mlp' cannot use a digits dataset"),
])
def test_a_model_on_the_wrong_kind_of_dataset_is_one_line(capsys, tmp_path, pick_demos,
                                                          tiny_digits, model, dataset,
                                                          fragment):
    path = pick_demos if dataset == "robot" else tiny_digits
    code, lines = one_line_error(capsys, ["train", "--model", model, "--dataset", str(path),
                                          "--out", str(tmp_path / "ck")])
    assert code == 2 and len(lines) == 1 and fragment in lines[0]
    assert not (tmp_path / "ck").exists()


BAD_CONFIGS = [
    ("mlp", {"hidden": 0}, "MLPConfig.hidden must be an integer >= 1"),
    ("mlp", {"layers": 2.5}, "MLPConfig.layers must be an integer"),
    ("mlp", {"width": 3}, "MLPConfig has no option(s) width"),
    ("ndp", {"k": 0}, "NDPPolicyConfig.k must be an integer >= 1"),
    ("ndp", {"k": "five"}, "NDPPolicyConfig.k must be an integer"),
    ("ndp", {"m": -3}, "NDPPolicyConfig.m must be an integer >= 1"),
    ("ndp", {"k": 10, "m": 5}, "m must be >= k"),
    ("ndp", {"m": 5}, "NDPPolicyConfig: m=5 Euler steps per plan diverge with alpha_z=25"),
    ("ndp", {"alpha_z": 50.0, "m": 12}, "m must exceed alpha_z / 4 = 12.5"),
    ("ndp", {"n_basis": 5000}, "NDPPolicyConfig.n_basis must be an integer >= 1 and <= 1000"),
    ("ndp", {"w_scale": 0}, "NDPPolicyConfig.w_scale must be a number > 0"),
    ("ndp", {"alpha_z": "stiff"}, "NDPPolicyConfig.alpha_z must be a number"),
    ("ndp", {"kernel": "box"}, "NDPPolicyConfig.kernel must be one of"),
    ("ndp", {"tau": True}, "NDPPolicyConfig.tau must be a number"),
    ("cnn-dmp", {"fit_ridge": -1}, "CNNDMPPolicyConfig.fit_ridge must be a number >= 0"),
    ("cnn-dmp", {"n_basis": 0}, "CNNDMPPolicyConfig.n_basis must be an integer >= 1"),
    ("mlp", {"gripper": "sometimes"}, "MLPConfig.gripper must be one of"),
]


@pytest.mark.slow
@pytest.mark.parametrize("model,config,fragment", BAD_CONFIGS,
                         ids=[f"{m}-{next(iter(c))}" for m, c, _ in BAD_CONFIGS])
def test_bad_policy_config_is_one_line(capsys, tmp_path, pick_demos, model, config, fragment):
    code, lines = one_line_error(capsys, ["train", "--model", model, "--dataset",
                                          str(pick_demos), "--out", str(tmp_path / "ck"),
                                          "--model-config", json.dumps(config)])
    assert code == 2 and len(lines) == 1, lines
    assert fragment in lines[0], lines[0]
    assert not (tmp_path / "ck").exists()


@pytest.mark.slow
def test_eval_cli_reports_success_with_an_interval_and_videos(capsys, tmp_path,
                                                             pick_checkpoints):
    import av

    out, video = tmp_path / "report.json", tmp_path / "videos"
    code = main(["eval", "--checkpoint", str(pick_checkpoints["ndp"]), "--episodes", "3",
                 "--workers", "1", "--video", str(video), "--video-episodes", "1",
                 "--out", str(out)])
    assert code == 0
    report = json.loads(out.read_text())
    assert report["seed"] == 1_000_000 and len(report["per_episode"]) == 3
    successes = sum(e["success"] for e in report["per_episode"])
    assert report["success_rate"] == successes / 3
    low, high = report["success_ci95"]
    assert 0 <= low <= report["success_rate"] <= high <= 1
    assert sorted(p.name for p in video.iterdir()) == [".ndp-il-output.json",
                                                        "episode_1000000.mp4"]
    with av.open(str(video / "episode_1000000.mp4")) as container:
        frames = sum(1 for _ in container.decode(video=0))
    assert frames == report["per_episode"][0]["steps"]
    assert "success" in capsys.readouterr().out


@pytest.mark.parametrize("argv,fragment", [
    (["--seed", "2"], "overlap the demonstration seeds 0..5"),
    (["--task", "throw"], "--task throw contradicts the checkpoint, a policy for pick"),
])
def test_eval_refusals_are_one_line(capsys, pick_checkpoints, argv, fragment):
    code, lines = one_line_error(capsys, ["eval", "--checkpoint",
                                          str(pick_checkpoints["mlp"]), *argv])
    assert code == 2 and len(lines) == 1 and fragment in lines[0]


def test_a_checkpoint_whose_config_names_another_task_is_refused_before_any_episode(
        capsys, pick_checkpoints, tmp_path):
    import shutil

    folder = tmp_path / "renamed"
    shutil.copytree(pick_checkpoints["mlp"], folder)
    config = json.loads((folder / "config.json").read_text())
    assert config["policy_spec"]["task"] == "pick"
    (folder / "config.json").write_text(json.dumps({**config, "task": "push"}))
    code = main(["eval", "--checkpoint", str(folder), "--episodes", "2", "--workers", "2"])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, err
    assert "its policy was built for pick" in lines[0] and "not for push" in lines[0]
    assert "%|" not in err and "Traceback" not in err  # before the progress bar and workers


def test_wilson_interval_known_values():
    from ndp_il.evaluation.robots import wilson_interval

    low, high = wilson_interval(0, 10)
    assert low == 0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = wilson_interval(5, 10)
    assert (low, high) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_a_robot_checkpoint_rebuilds_without_the_dataset(pick_checkpoints, tmp_path):
    import shutil

    copy = tmp_path / "moved"
    shutil.copytree(pick_checkpoints["mlp"], copy)
    policy, normalizer, config = load_model(copy)
    assert config["kind"] == "robot"
    assert torch.allclose(policy.obs_mean, torch.tensor(normalizer.stats["observation"][0]))
    from ndp_il.evaluation.robots import evaluate_robot_checkpoint

    bad = tmp_path / "digit_like"
    shutil.copytree(copy, bad)
    cfg = json.loads((bad / "config.json").read_text())
    cfg.update(kind="digits", model="ndp")
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(NdpError, match="not a robot policy"):
        evaluate_robot_checkpoint(bad, episodes=1)


@pytest.fixture(scope="session")
def pick_video_demos(tmp_path_factory):
    """Two short expert Pick episodes with the camera stream (8 steps each: software rendering
    is slow on a CPU; docs/benchmarks.md)."""
    from ndp_il.collection.collect import collect
    from ndp_il.experts import load_expert

    root = tmp_path_factory.mktemp("robot_video") / "pick_video"
    collect("pick", root, 2, load_expert("pick").act, seed=0, video=True, max_steps=8,
            progress=False)
    return root


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cnn", "ndp"])
def test_image_policies_train_on_camera_frames(pick_video_demos, tmp_path, name):
    from ndp_il.envs.registry import make_camera_env
    from ndp_il.envs.rollout import run_episode

    out = tmp_path / name
    metrics = train(name, pick_video_demos, out, TrainConfig(epochs=10, batch_size=8, lr=1e-3),
                    {"k": 4} if name == "ndp" else None, progress=False)
    assert metrics[-1]["train_loss"] < metrics[0]["train_loss"]
    policy, _, config = load_model(out)
    assert policy.uses_images and config["camera"] == "observation.images.side"
    assert policy.state_index.tolist() == list(policy.spec.robot_index)  # no cube position
    env, _ = make_camera_env("pick", 0, "side")
    runs = []
    for _ in range(2):
        policy.reset()
        episode = run_episode(env, policy.env_policy(env), 0, success_at_any_step=False,
                              max_steps=8)
        runs.append(np.stack(episode.actions))
    env.close()
    assert np.array_equal(runs[0], runs[1])


def test_a_digit_checkpoint_on_a_robot_dataset_is_one_line(capsys, tiny_checkpoints,
                                                           pick_demos):
    code, lines = one_line_error(capsys, ["eval", "--checkpoint", str(tiny_checkpoints["ndp"]),
                                          "--dataset", str(pick_demos), "--no-trace"])
    assert code == 2 and len(lines) == 1 and "is not a digit-writing dataset" in lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cnn", "ndp"])
def test_image_policies_resume_exactly_and_evaluate_alike_on_any_worker_count(
        pick_video_demos, tmp_path, name):
    from ndp_il.evaluation.robots import evaluate_robot_checkpoint

    config = TrainConfig(epochs=4, batch_size=8, lr=1e-3)
    model_config = {"k": 4} if name == "ndp" else None
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train(name, pick_video_demos, straight, config, model_config, progress=False)
    train(name, pick_video_demos, resumed, TrainConfig(**{**config.to_dict(), "epochs": 2}),
          model_config, progress=False)
    train(name, pick_video_demos, resumed, config, None, resume=True, progress=False)
    a, _, _ = load_model(straight)
    b, _, _ = load_model(resumed)
    for key, value in a.state_dict().items():
        assert torch.equal(value, b.state_dict()[key]), key
    reports = [evaluate_robot_checkpoint(straight, episodes=2, seed=1000, workers=w,
                                         progress=False) for w in (1, 2)]
    assert reports[0]["per_episode"] == reports[1]["per_episode"]
