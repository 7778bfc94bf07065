"""ndp-il dataset merge: shards joined by lerobot's aggregate_datasets equal one collection;
mismatched sources are refused in one line with nothing written."""

import dataclasses
import hashlib
import json
import shutil

import numpy as np
import pytest

from ndp_il.cli import main
from ndp_il.collection.collect import collect
from ndp_il.core.errors import NdpError
from ndp_il.data.merge import merge_datasets
from ndp_il.data.reader import read_columns, read_layout, vector_frames
from ndp_il.envs.runner import ScriptedSource

VALUES = ("observation.state", "observation.environment_state", "action", "sim_state",
          "next.reward", "next.success", "episode_seed", "frame_index", "episode_index",
          "index")


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    """Six scripted Pick episodes from seed 20: collected at once, and as shards 0/2 and 1/2
    (the second with two workers), merged in the wrong order."""
    root = tmp_path_factory.mktemp("merge")
    pick = ScriptedSource("pick")
    collect("pick", root / "all", 6, pick, seed=20, progress=False)
    collect("pick", root / "s0", 6, pick, seed=20, shard="0/2", progress=False)
    collect("pick", root / "s1", 6, pick, seed=20, shard="1/2", workers=2, progress=False)
    merge_datasets([root / "s1", root / "s0"], root / "merged")
    return root


def files_of(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def episodes_of(root):
    """Every value column, split by episode."""
    layout = read_layout(root)
    columns = read_columns(layout, list(VALUES))
    bounds = layout.episode_bounds()
    return {name: [vector_frames(columns[name], "float64")[a:b] for a, b in bounds]
            for name in VALUES}


@pytest.mark.slow
def test_merged_shards_equal_one_collection(shards):
    one, merged = episodes_of(shards / "all"), episodes_of(shards / "merged")
    for name in VALUES:
        assert len(one[name]) == len(merged[name]) == 6
        for a, b in zip(one[name], merged[name], strict=True):
            np.testing.assert_array_equal(a, b, err_msg=name)
    info = [json.loads((shards / d / "meta/info.json").read_text()) for d in ("all", "merged")]
    assert info[0]["features"] == info[1]["features"]
    assert info[0]["total_frames"] == info[1]["total_frames"] == 300
    stats = [json.loads((shards / d / "meta/stats.json").read_text()) for d in ("all", "merged")]
    assert list(stats[0]) == list(stats[1])  # the same features, in our fixed order
    for key in stats[0]:
        assert list(stats[0][key]) == list(stats[1][key]), key
        for name, value in stats[0][key].items():
            np.testing.assert_allclose(stats[1][key][name], value, rtol=1e-12, atol=1e-12,
                                       err_msg=f"{key} {name}")
    meta = json.loads((shards / "merged/meta/ndp_il.json").read_text())
    assert meta["episode_seeds"] == list(range(20, 26)) and meta["seed"] == 20
    assert meta["next_attempt"] == 6 and meta["task"] == "pick"
    assert [s["shard"] for s in meta["merge"]["sources"]] == ["0/2", "1/2"]
    assert meta["merge"]["seed_ranges"] == [[20, 23], [23, 26]]


@pytest.mark.slow
def test_lerobot_loads_the_merge_like_the_collection(shards):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    one = LeRobotDataset("local/all", root=shards / "all")
    merged = LeRobotDataset("local/merged", root=shards / "merged")
    assert merged.num_episodes == 6 and merged.num_frames == 300
    for i in (0, 149, 150, 299):
        for key in ("observation.state", "action", "episode_index", "index", "episode_seed"):
            assert (one[i][key] == merged[i][key]).all(), (i, key)


@pytest.mark.slow
def test_the_merge_is_the_same_for_any_order_of_the_shards(shards, tmp_path):
    summary = merge_datasets([shards / "s0", shards / "s1"], tmp_path / "merged")
    assert summary["sources"] == [str(shards / "s0"), str(shards / "s1")]
    assert summary["missing_shards"] == []
    assert files_of(tmp_path / "merged") == files_of(shards / "merged")


@pytest.mark.slow
def test_a_merge_merges_again_and_cannot_be_resumed(shards, tmp_path):
    collect("pick", tmp_path / "more", 2, ScriptedSource("pick"), seed=26, progress=False)
    summary = merge_datasets([shards / "merged", tmp_path / "more"], tmp_path / "bigger")
    assert summary["episodes"] == 8
    meta = json.loads((tmp_path / "bigger/meta/ndp_il.json").read_text())
    assert meta["episode_seeds"] == list(range(20, 28))
    stats = json.loads((tmp_path / "bigger/meta/stats.json").read_text())
    assert stats["episode_index"]["max"] == [7] and stats["index"]["max"] == [399]
    with pytest.raises(NdpError, match="is a merge of 2 datasets"):
        collect("pick", tmp_path / "bigger", 9, ScriptedSource("pick"), resume=True,
                progress=False)


@pytest.mark.slow
def test_the_merged_dataset_trains(shards, tmp_path, capsys):
    assert main(["dataset", "merge", str(shards / "s0"), str(shards / "s1"), "--out",
                 str(tmp_path / "merged")]) == 0
    assert "6 episodes (300 frames) from 2 datasets, seeds 20..22, 23..25" in \
        capsys.readouterr().out
    assert main(["train", "--model", "mlp", "--epochs", "1", "--dataset",
                 str(tmp_path / "merged"), "--out", str(tmp_path / "ck")]) == 0
    assert (tmp_path / "ck" / "model.safetensors").is_file()


# --- refused merges: one line, nothing written -------------------------------------------
def _other_task(root):
    collect("push", root / "push", 2, ScriptedSource("push"), seed=300, max_steps=3,
            progress=False)
    return "push", "holds task 'pick' but"


def _other_fps(root, monkeypatch):
    import ndp_il.collection.collect as module

    real = module.task_spec
    monkeypatch.setattr(module, "task_spec", lambda task: dataclasses.replace(
        real(task), control_hz=10.0))
    collect("pick", root / "slow", 2, ScriptedSource("pick"), seed=300, progress=False)
    monkeypatch.setattr(module, "task_spec", real)
    return "slow", "at 20 fps but"


def _video(root):
    collect("pick", root / "camera", 2, ScriptedSource("pick"), seed=300, video=True,
            max_steps=3, progress=False)
    return "camera", "has no camera stream but"


def _overlapping(root):
    return "all", "overlap: a merge needs disjoint seed ranges"


def _unfinished(root):
    shutil.copytree(root / "s1", root / "unfinished")
    meta = json.loads((root / "unfinished/meta/ndp_il.json").read_text())
    meta["episodes"] = 5  # asked for more than it holds, as an interrupted collection
    (root / "unfinished/meta/ndp_il.json").write_text(json.dumps(meta))
    return "unfinished", "is not finished: 3 of its 5 episodes"


def _not_collected(root):
    shutil.copytree(root / "s1", root / "foreign")
    (root / "foreign/meta/ndp_il.json").unlink()
    return "foreign", "was not written by `ndp-il collect`"


CASES = {"other-task": _other_task, "other-fps": _other_fps, "state-and-video": _video,
         "overlapping-seeds": _overlapping, "unfinished": _unfinished,
         "not-collected": _not_collected}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_mismatched_sources_are_refused_with_nothing_written(shards, tmp_path_factory,
                                                             monkeypatch, case):
    root = tmp_path_factory.mktemp(case)
    for name in ("all", "s0", "s1"):
        shutil.copytree(shards / name, root / name)
    make = CASES[case]
    other, fragment = make(root, monkeypatch) if case == "other-fps" else make(root)
    before = {name: files_of(root / name) for name in ("s0", other)}
    out = root / "out"
    with pytest.raises(NdpError, match=fragment) as caught:
        merge_datasets([root / "s0", root / other], out)
    assert "\n" not in str(caught.value)
    assert not out.exists()
    assert not [p for p in root.iterdir() if p.name.startswith(".")], "a temporary was left"
    assert {name: files_of(root / name) for name in ("s0", other)} == before


@pytest.mark.slow
def test_a_refused_overwrite_keeps_the_old_merge(shards, tmp_path):
    out = tmp_path / "merged"
    shutil.copytree(shards / "merged", out)
    before = files_of(out)
    with pytest.raises(NdpError, match="overlap"):
        merge_datasets([shards / "s0", shards / "all"], out, overwrite=True)
    assert files_of(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["merged"]


@pytest.mark.slow
def test_a_source_being_collected_is_refused(shards, tmp_path):
    from ndp_il.core.atomic import lock_output

    with lock_output(shards / "s1"), \
            pytest.raises(NdpError, match="is being written by ndp-il pid"):
        merge_datasets([shards / "s0", shards / "s1"], tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_merge_of_some_shards_says_which_are_missing(tmp_path):
    pick = ScriptedSource("pick")
    for i in (0, 2):
        collect("pick", tmp_path / f"s{i}", 3, pick, seed=0, shard=f"{i}/3", max_steps=2,
                progress=False)
    summary = merge_datasets([tmp_path / "s2", tmp_path / "s0"], tmp_path / "out")
    assert summary["missing_shards"] == ["1/3"] and summary["seed_ranges"] == [[0, 1], [2, 3]]


def test_shards_of_other_action_noise_are_refused(tmp_path):
    def policy(s):
        return np.tanh(np.asarray(s[:7], np.float32))

    for name, noise, seed in (("a", 0.1, 0), ("b", 0.2, 2)):
        collect("pick", tmp_path / name, 2, policy, seed=seed, max_steps=3, action_noise=noise,
                progress=False)
    with pytest.raises(NdpError, match="with action_noise .* but .* with"):
        merge_datasets([tmp_path / "a", tmp_path / "b"], tmp_path / "out")
    assert not (tmp_path / "out").exists()
