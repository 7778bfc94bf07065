import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from ndp_il.collection.collect import collect
from ndp_il.core.errors import NdpError
from ndp_il.data.backend import video_backend
from ndp_il.envs.jaco_scripted import scripted_pick_action


class ScriptedPick:
    """A policy that asks the scripted controller (it reads the env it is bound to)."""

    def __init__(self, fail_on_call=None):
        self.env, self.calls, self.fail_on_call = None, 0, fail_on_call

    def __call__(self, obs):
        self.calls += 1
        if self.fail_on_call is not None and self.calls == self.fail_on_call:
            raise KeyboardInterrupt
        return scripted_pick_action(self.env)


@pytest.fixture
def bind_env(monkeypatch):
    """Give ScriptedPick policies access to the env that collect() makes."""
    import ndp_il.collection.collect as module

    policies = []
    real_make_env = module.make_env

    def make_env(*args, **kwargs):
        env = real_make_env(*args, **kwargs)
        for policy in policies:
            policy.env = env
        return env

    monkeypatch.setattr(module, "make_env", make_env)
    return policies.append


def load(root):
    return LeRobotDataset("local/x", root=root, video_backend=video_backend())


def test_collect_writes_a_lerobot_dataset_of_the_rollouts(tmp_path, bind_env):
    policy = ScriptedPick()
    bind_env(policy)
    summary = collect("pick", tmp_path / "pick", 2, policy, seed=7, progress=False)
    assert summary["episodes"] == 2 and summary["frames"] == 100
    ds = load(tmp_path / "pick")
    assert ds.num_episodes == 2 and ds.num_frames == 100
    item = ds[49]
    assert item["observation.state"].shape == (29,) and item["action"].shape == (7,)
    assert item["observation.environment_state"].shape == (3,)  # the cube
    assert bool(item["next.done"]) and not bool(ds[48]["next.done"])
    assert int(item["episode_seed"]) == 7 and int(ds[50]["episode_seed"]) == 8
    assert item["task"] == "pick up the cube and hold it up"
    assert bool(item["next.success"])  # the scripted pick holds the cube at the end
    meta = json.loads((tmp_path / "pick" / "meta" / "ndp_il.json").read_text())
    assert meta["episode_seeds"] == [7, 8] and meta["next_attempt"] == 2


@pytest.mark.slow
def test_interrupted_collection_loads_and_resumes_to_the_same_dataset(tmp_path, bind_env):
    full_policy, broken, again = ScriptedPick(), ScriptedPick(fail_on_call=50 * 2 + 10), \
        ScriptedPick()
    for p in (full_policy, broken, again):
        bind_env(p)
    collect("pick", tmp_path / "full", 3, full_policy, seed=1, progress=False)
    with pytest.raises(KeyboardInterrupt):
        collect("pick", tmp_path / "part", 3, broken, seed=1, progress=False)
    partial = load(tmp_path / "part")
    assert partial.num_episodes == 2  # the two completed episodes survived
    collect("pick", tmp_path / "part", 3, again, seed=1, resume=True, progress=False)
    a, b = load(tmp_path / "full"), load(tmp_path / "part")
    assert a.num_frames == b.num_frames == 150
    for name in ("meta/info.json", "meta/stats.json"):
        assert (tmp_path / "full" / name).read_bytes() == (tmp_path / "part" / name).read_bytes()
    for i in (0, 60, 149):
        assert torch.equal(a[i]["observation.state"], b[i]["observation.state"])
        assert torch.equal(a[i]["action"], b[i]["action"])
        assert int(a[i]["index"]) == int(b[i]["index"])


class EveryOtherEpisodeFails(ScriptedPick):
    """Scripted pick in even attempts, do-nothing in odd ones (Jaco episodes are 50 steps)."""

    def __call__(self, obs):
        self.calls += 1
        if ((self.calls - 1) // 50) % 2:
            return np.zeros(7, np.float32)
        return scripted_pick_action(self.env)


def test_only_success_skips_failures(tmp_path, bind_env):
    policy = EveryOtherEpisodeFails()
    bind_env(policy)
    summary = collect("pick", tmp_path / "x", 2, policy, seed=0, only_success=True,
                      progress=False)
    assert summary["episodes"] == 2 and summary["attempts"] == 3
    assert summary["success_rate"] == pytest.approx(2 / 3)
    meta = json.loads((tmp_path / "x" / "meta" / "ndp_il.json").read_text())
    assert meta["episode_seeds"] == [0, 2] and meta["next_attempt"] == 3
    with pytest.raises(NdpError, match="gave up after 3 attempts"):
        collect("pick", tmp_path / "y", 1, lambda obs: np.zeros(7), seed=0,
                only_success=True, max_attempts=3, progress=False)
    assert not (tmp_path / "y").exists()  # nothing collected: no half-made dataset left


def test_collect_refuses_bad_requests(tmp_path):
    with pytest.raises(NdpError, match="unknown task"):
        collect("juggle", tmp_path / "a", 1, lambda obs: np.zeros(7), progress=False)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "keep.txt").write_text("x")
    with pytest.raises(NdpError, match="already exists"):
        collect("pick", tmp_path / "b", 1, lambda obs: np.zeros(7), progress=False)
    assert (tmp_path / "b" / "keep.txt").read_text() == "x"
    with pytest.raises(NdpError, match="non-finite action"):
        collect("pick", tmp_path / "c", 1, lambda obs: np.full(7, np.nan), progress=False)
    with pytest.raises(NdpError, match="cannot resume"):
        collect("pick", tmp_path / "d", 1, lambda obs: np.zeros(7), resume=True, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize(("image_format", "dtype"), [(None, "video"), ("png", "image")])
def test_collect_with_video_records_camera_frames(tmp_path, image_format, dtype):
    summary = collect("pick", tmp_path / "v", 1, lambda obs: np.zeros(7), seed=0, video=True,
                      image_format=image_format, max_steps=5, progress=False)
    assert summary["frames"] == 5
    ds = load(tmp_path / "v")
    keys = [k for k in ds.features if k.startswith("observation.images.")]
    assert len(keys) == 1 and ds.features[keys[0]]["dtype"] == dtype
    videos = sorted((tmp_path / "v").rglob("*.mp4"))
    assert [p.name for p in videos] == (["file-000.mp4"] if dtype == "video" else [])
    frame = ds[0][keys[0]]
    assert frame.shape[0] == 3 and frame.shape[1] > 32 and float(frame.std()) > 0


@pytest.mark.slow
def test_a_sigterm_mid_episode_leaves_every_completed_episode(tmp_path):
    import subprocess
    import sys

    script = f"""
import os, signal, numpy as np
from ndp_il.collection.collect import collect
calls = [0]
def policy(obs):
    calls[0] += 1
    if calls[0] == 50 * 3 + 7:  # inside the 4th episode
        os.kill(os.getpid(), signal.SIGTERM)
    return np.zeros(7, np.float32)
collect("pick", r"{tmp_path / 'killed'}", 10, policy, seed=0, progress=False)
"""
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode != 0  # it was interrupted
    ds = load(tmp_path / "killed")
    assert ds.num_episodes == 3 and ds.num_frames == 150


COLLECT_SCRIPT = """
import numpy as np
from ndp_il.collection.collect import collect
collect("pick", {root!r}, 3, lambda obs: np.tanh(obs[:7]), seed=2, max_steps=5, flush_every=2,
        progress=False)
"""


@pytest.mark.slow
def test_the_same_seed_gives_the_same_bytes_in_another_process(tmp_path):
    """Every file, stats.json included (lerobot's aggregate_stats iterates a set)."""
    here, there = tmp_path / "here", tmp_path / "there"
    collect("pick", here, 3, lambda obs: np.tanh(obs[:7]), seed=2, max_steps=5, flush_every=2,
            progress=False)
    hash_seed = "2" if os.environ.get("PYTHONHASHSEED") == "1" else "1"
    subprocess.run([sys.executable, "-c", COLLECT_SCRIPT.format(root=str(there))], check=True,
                   env={**os.environ, "PYTHONHASHSEED": hash_seed})
    files = sorted(p.relative_to(here) for p in here.rglob("*") if p.is_file())
    assert sorted(p.relative_to(there) for p in there.rglob("*") if p.is_file()) == files
    assert len(files) >= 8
    for name in files:
        assert (here / name).read_bytes() == (there / name).read_bytes(), name


def test_a_resumed_summary_counts_the_whole_dataset_and_this_run_apart(tmp_path, bind_env):
    first, second = EveryOtherEpisodeFails(), EveryOtherEpisodeFails()
    bind_env(first)
    bind_env(second)
    collect("pick", tmp_path / "x", 2, first, seed=0, only_success=True, progress=False)
    # attempts 0 (success), 1 (failure), 2 (success); the resumed run: 3 (success)
    summary = collect("pick", tmp_path / "x", 3, second, resume=True, progress=False)
    assert (summary["episodes"], summary["frames"], summary["attempts"]) == (3, 150, 4)
    assert summary["success_rate"] == pytest.approx(3 / 4)
    assert (summary["new_episodes"], summary["new_frames"], summary["new_attempts"]) == \
        (1, 50, 1)
    assert summary["new_success_rate"] == 1.0 and summary["steps_per_s"] > 0
    meta = json.loads((tmp_path / "x" / "meta" / "ndp_il.json").read_text())
    assert meta["attempts_succeeded"] == 3 and meta["next_attempt"] == 4


@pytest.mark.slow
def test_the_cli_passes_image_format_and_refuses_unknown_ones_in_one_line(tmp_path):
    out = tmp_path / "png"
    command = [sys.executable, "-m", "ndp_il.cli", "collect", "--task", "pick", "--episodes",
               "1", "--max-steps", "2", "--video", "--out", str(out)]
    bad = subprocess.run([*command, "--image-format", "gif"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "--image-format" in bad.stderr and "Traceback" not in bad.stderr
    good = subprocess.run([*command, "--image-format", "png"], capture_output=True, text=True)
    assert good.returncode == 0, good.stderr
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"]["observation.images.side"]["dtype"] == "image"
