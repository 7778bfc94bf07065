"""collect --workers W (the same dataset for any W) and collect --shard I/N (the seed rule)."""

import hashlib
import json
from dataclasses import dataclass

import numpy as np
import pytest

from ndp_il.cli import main
from ndp_il.collection.collect import collect
from ndp_il.collection.shards import Shard, parse_shard, plan_shard
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import scripted_teacher
from ndp_il.envs.runner import ActingPolicy, ScriptedSource

CUBE_Y = 29  # s[29]: the cube's y at reset (about half the seeds put it above 0)


@dataclass(frozen=True)
class PickWhenCubeLeft:
    """The scripted pick when the cube starts at y > 0, else no motion (a failure): episodes
    fail or succeed by their seed alone, in any process."""

    task: str = "pick"
    camera: str | None = None

    def build(self, env):
        teacher, still = scripted_teacher("pick"), np.zeros(7, np.float32)
        return ActingPolicy(lambda s: teacher(env, s) if s[CUBE_Y] > 0 else still)


def files_of(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def meta_of(root):
    return json.loads((root / "meta/ndp_il.json").read_text())


@pytest.mark.slow
def test_one_and_two_workers_write_the_same_bytes(tmp_path):
    options = {"seed": 5, "progress": False, "flush_every": 3}
    one = collect("pick", tmp_path / "w1", 4, ScriptedSource("pick"), workers=1, **options)
    two = collect("pick", tmp_path / "w2", 4, ScriptedSource("pick"), workers=2, **options)
    assert one["episodes"] == two["episodes"] == 4 and one["frames"] == two["frames"] == 200
    files = files_of(tmp_path / "w1")
    assert len(files) >= 6 and files == files_of(tmp_path / "w2")
    assert meta_of(tmp_path / "w2")["episode_seeds"] == [5, 6, 7, 8]


@pytest.mark.slow
def test_only_success_keeps_the_same_episodes_with_workers(tmp_path):
    options = {"seed": 0, "progress": False, "only_success": True, "max_steps": 50}
    one = collect("pick", tmp_path / "w1", 3, PickWhenCubeLeft(), workers=1, **options)
    two = collect("pick", tmp_path / "w2", 3, PickWhenCubeLeft(), workers=2, **options)
    assert one["attempts"] == two["attempts"] > 3  # some attempts failed and were skipped
    assert files_of(tmp_path / "w1") == files_of(tmp_path / "w2")
    meta = meta_of(tmp_path / "w2")
    assert meta["next_attempt"] == one["attempts"] and len(meta["episode_seeds"]) == 3


@pytest.mark.slow
def test_a_camera_collection_is_the_same_with_workers(tmp_path):
    options = {"seed": 2, "progress": False, "video": True, "max_steps": 4}  # AV1 video
    collect("pick", tmp_path / "w1", 2, ScriptedSource("pick"), workers=1, **options)
    collect("pick", tmp_path / "w2", 2, ScriptedSource("pick"), workers=2, **options)
    assert files_of(tmp_path / "w1") == files_of(tmp_path / "w2")


@pytest.mark.slow
def test_an_in_memory_policy_renders_in_workers_as_in_one_process(tmp_path):
    """A function of the caller reaches rendering workers by value (no fork, no spawn limit)."""
    def policy(s):
        return np.tanh(np.asarray(s[:7], np.float32))

    options = {"seed": 2, "progress": False, "video": True, "max_steps": 3}
    collect("pick", tmp_path / "w1", 2, policy, workers=1, **options)
    collect("pick", tmp_path / "w2", 2, policy, workers=2, **options)
    assert files_of(tmp_path / "w1") == files_of(tmp_path / "w2")


def test_a_policy_that_cannot_reach_workers_is_refused_before_anything_is_written(tmp_path):
    import threading

    lock = threading.Lock()
    with pytest.raises(NdpError, match="the policy cannot be sent to worker processes"):
        collect("pick", tmp_path / "x", 2, lambda s: lock and np.zeros(7), workers=2,
                progress=False)
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_an_interrupted_worker_collection_resumes_to_the_same_dataset(tmp_path):
    calls = [0]

    def stops_in_episode_three(s):
        calls[0] += 1
        if calls[0] == 2 * 5 + 3:
            raise KeyboardInterrupt
        return np.tanh(np.asarray(s[:7], np.float32))

    options = {"seed": 9, "progress": False, "max_steps": 5, "flush_every": 2}
    collect("pick", tmp_path / "full", 4, lambda s: np.tanh(np.asarray(s[:7], np.float32)),
            workers=2, **options)
    with pytest.raises(KeyboardInterrupt):
        collect("pick", tmp_path / "part", 4, stops_in_episode_three, **options)
    assert meta_of(tmp_path / "part")["episode_seeds"] == [9, 10]
    collect("pick", tmp_path / "part", 4, lambda s: np.tanh(np.asarray(s[:7], np.float32)),
            workers=2, resume=True, **options)
    full, part = files_of(tmp_path / "full"), files_of(tmp_path / "part")
    for name in ("meta/info.json", "meta/stats.json", "meta/ndp_il.json"):
        assert full[name] == part[name], name


# --- shards ---------------------------------------------------------------------------------
def test_the_shard_seed_rule():
    """Shard I of N of E episodes from S: episodes floor(I E / N) .. and the seed block
    S + f floor(I E / N) .. S + f floor((I + 1) E / N), f = 1 (20 with --only-success)."""
    blocks = [plan_shard(Shard(i, 3), 10, 100, only_success=False) for i in range(3)]
    assert [(p.first_episode, p.episodes) for p in blocks] == [(0, 3), (3, 3), (6, 4)]
    assert [(p.first_seed, p.end_seed) for p in blocks] == [(100, 103), (103, 106), (106, 110)]
    picky = [plan_shard(Shard(i, 3), 10, 100, only_success=True) for i in range(3)]
    assert [(p.first_seed, p.end_seed) for p in picky] == [(100, 160), (160, 220), (220, 300)]
    assert picky[2].max_attempts == 20 * 4
    with pytest.raises(NdpError, match="needs episodes of at least 3"):
        plan_shard(Shard(0, 3), 2, 0, only_success=False)
    with pytest.raises(NdpError, match="beyond 2147483647"):
        plan_shard(Shard(1, 2), 10, 2**31 - 5, only_success=False)


@pytest.mark.parametrize(("text", "fragment"), [
    ("0/0", "the number of shards must be at least 1"), ("3/2", "must be below 2"),
    ("2/2", "must be below 2"), ("a/b", "^shard must be I/N"), ("-1/2", "^shard must be I/N"),
    ("1", "^shard must be I/N"), ("", "^shard must be I/N")])
def test_bad_shards_are_one_line(text, fragment):
    with pytest.raises(NdpError, match=fragment) as caught:
        parse_shard(text)
    assert "\n" not in str(caught.value)


def test_parse_shard_reads_i_of_n():
    assert parse_shard("1/4") == Shard(1, 4) and parse_shard(" 0 / 1 ") == Shard(0, 1)


@pytest.mark.slow
def test_shards_hold_their_seed_blocks_and_record_them(tmp_path):
    options = {"seed": 30, "progress": False, "max_steps": 3}
    policy = ScriptedSource("pick")
    collect("pick", tmp_path / "s1", 5, policy, shard="1/2", **options)
    meta = meta_of(tmp_path / "s1")
    assert meta["episode_seeds"] == [32, 33, 34] and meta["seed"] == 32
    assert meta["shard"] == {"index": 1, "count": 2, "total_episodes": 5, "base_seed": 30,
                             "attempts_per_episode": 1, "first_episode": 2, "episodes": 3,
                             "first_seed": 32, "end_seed": 35}
    summary = collect("pick", tmp_path / "s1", None, policy, resume=True, **options)
    assert summary["episodes"] == 3  # the shard's own count, not 100
    with pytest.raises(NdpError, match="^shard 0/2 contradicts"):
        collect("pick", tmp_path / "s1", None, policy, resume=True, shard="0/2", **options)
    with pytest.raises(NdpError, match="^episodes 6 contradicts the shard"):
        collect("pick", tmp_path / "s1", 6, policy, resume=True, **options)
    with pytest.raises(NdpError, match="^seed 31 contradicts"):
        collect("pick", tmp_path / "s1", None, policy, resume=True,
                **{**options, "seed": 31})


def test_an_only_success_shard_gives_up_at_the_end_of_its_block(tmp_path):
    with pytest.raises(NdpError, match="gave up after 20 attempts: 0 of 1 episodes"):
        collect("pick", tmp_path / "s", 2, lambda s: np.zeros(7), shard="1/2", seed=0,
                only_success=True, max_steps=2, progress=False)
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_collect_shard_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "s0"
    assert main(["collect", "--task", "pick", "--episodes", "3", "--shard", "0/3",
                 "--max-steps", "2", "--seed", "7", "--workers", "2", "--out", str(out)]) == 0
    assert "shard 0/3, seeds from 7" in capsys.readouterr().out
    assert meta_of(out)["episode_seeds"] == [7]
    assert main(["collect", "--task", "pick", "--episodes", "3", "--shard", "3/3",
                 "--out", str(tmp_path / "bad")]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and "must be below 3" in lines[0]
    assert not (tmp_path / "bad").exists()


# --- stopping a collection with workers ----------------------------------------------------
def _processes_naming(text):
    """Pids of live processes whose command line holds ``text`` (forked workers do)."""
    import os

    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as f:
                    if text.encode() in f.read():
                        found.append(int(entry))
            except OSError:
                pass
    return found


@pytest.mark.slow
@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGKILL"])
def test_a_stopped_worker_collection_leaves_no_worker_and_resumes(tmp_path, signal_name):
    import signal
    import subprocess
    import sys
    import time

    from ndp_il.data.validate import validate_dataset

    out = tmp_path / "stopped"
    process = subprocess.Popen(
        [sys.executable, "-m", "ndp_il.cli", "collect", "--task", "pick", "--episodes", "400",
         "--workers", "2", "--seed", "3", "--out", str(out)], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 180
    while not (out / "meta/ndp_il.json").is_file() \
            or len(meta_of(out)["episode_seeds"]) < 10:  # past the first flush
        assert time.monotonic() < deadline and process.poll() is None, process.communicate()
        time.sleep(0.2)
    process.send_signal(getattr(signal, signal_name))
    _, err = process.communicate(timeout=120)
    assert "Traceback" not in err, err
    if signal_name == "SIGINT":
        assert process.returncode == 130
        lines = [line for line in err.replace("\r", "\n").splitlines()
                 if line.strip() and "%|" not in line and not line.startswith("collect ")]
        assert len(lines) == 1 and "interrupted" in lines[0], err
    deadline = time.monotonic() + 30  # workers end with their parent, even after SIGKILL
    while _processes_naming(str(out)):
        assert time.monotonic() < deadline, "a worker outlived the collection"
        time.sleep(0.2)
    from ndp_il.core.atomic import wait_for_output

    assert wait_for_output(out, 120), "the dataset writer never finished"
    assert main(["collect", "--task", "pick", "--episodes", "12", "--workers", "2",
                 "--out", str(out), "--resume"]) == 0
    assert validate_dataset(out) == []
    seeds = meta_of(out)["episode_seeds"]
    assert seeds[:12] == list(range(3, 15)) and seeds == list(range(3, 3 + len(seeds)))
