import json

import pytest
import torch
from safetensors.torch import load_file

from ndp_il.core.errors import NdpError
from ndp_il.training.checkpoint import load_model
from ndp_il.training.loop import TrainConfig, train


def test_checkpoint_folder_has_every_artefact(tiny_checkpoints):
    for name, folder in tiny_checkpoints.items():
        for file in ("config.json", "model.safetensors", "normalization.json",
                     "train_state.pt", "metrics.jsonl", "loss_curve.png"):
            assert (folder / file).is_file(), (name, file)
        config = json.loads((folder / "config.json").read_text())
        assert config["model"] == name and config["epoch"] == 2
        metrics = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
        assert [m["epoch"] for m in metrics] == [1, 2]
        assert all("test_px2" in m and "train_px2" in m for m in metrics)
        model, normalizer, _ = load_model(folder)
        assert type(model).model_name == name
        assert normalizer.stats["position"][1][0] > 0
    cnn_dmp_weights = load_file(str(tiny_checkpoints["cnn-dmp"] / "model.safetensors"))
    assert "bounds" in cnn_dmp_weights  # the parameter scaling travels with the weights


@pytest.mark.slow
def test_same_seed_gives_identical_cpu_losses(tiny_digits, tmp_path):
    config = TrainConfig(epochs=2, batch_size=10, eval_every=2, seed=4)
    a = train("ndp", tiny_digits, tmp_path / "a", config, progress=False)
    b = train("ndp", tiny_digits, tmp_path / "b", config, progress=False)
    assert [m["train_loss"] for m in a] == [m["train_loss"] for m in b]
    c = train("ndp", tiny_digits, tmp_path / "c",
              TrainConfig(epochs=2, batch_size=10, eval_every=2, seed=5), progress=False)
    assert [m["train_loss"] for m in a] != [m["train_loss"] for m in c]


@pytest.mark.slow
def test_resume_continues_exactly_like_an_uninterrupted_run(tiny_digits, tmp_path):
    full = train("cnn", tiny_digits, tmp_path / "full",
                 TrainConfig(epochs=3, batch_size=10, eval_every=1), progress=False)
    train("cnn", tiny_digits, tmp_path / "part",
          TrainConfig(epochs=1, batch_size=10, eval_every=1), progress=False)
    resumed = train("cnn", tiny_digits, tmp_path / "part",
                    TrainConfig(epochs=3, batch_size=10, eval_every=1), resume=True,
                    progress=False)
    assert [m["epoch"] for m in resumed] == [1, 2, 3]
    assert [m["train_loss"] for m in resumed] == pytest.approx(
        [m["train_loss"] for m in full], rel=1e-6)
    # the checkpoint names who trained it: the start and the resume, each with its commit
    trained_by = json.loads((tmp_path / "part" / "config.json").read_text())["trained_by"]
    assert [t["from_epoch"] for t in trained_by] == [0, 1]
    assert all({"commit", "command", "machine"} <= set(t) for t in trained_by)
    assert len(json.loads((tmp_path / "full" / "config.json").read_text())["trained_by"]) == 1


def test_training_refuses_bad_requests(tiny_digits, tiny_checkpoints, tmp_path, monkeypatch):
    config = TrainConfig(epochs=1, batch_size=10)
    with pytest.raises(NdpError, match="unknown model"):
        train("transformer", tiny_digits, tmp_path / "x", config, progress=False)
    with pytest.raises(NdpError, match="already exists"):
        train("ndp", tiny_digits, tiny_checkpoints["ndp"], config, progress=False)
    with pytest.raises(NdpError, match="holds a 'cnn' checkpoint"):
        train("ndp", tiny_digits, tiny_checkpoints["cnn"], config, resume=True, progress=False)
    with pytest.raises(NdpError, match="does not exist"):
        train("ndp", tmp_path / "nowhere", tmp_path / "y", config, progress=False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(NdpError, match="CUDA is not available"):
        train("ndp", tiny_digits, tmp_path / "z", TrainConfig(device="cuda"), progress=False)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.mark.slow
def test_a_failed_overwrite_run_leaves_the_previous_checkpoint_untouched(tiny_digits, tmp_path,
                                                                         monkeypatch):
    import ndp_il.training.loop as train_module

    out = tmp_path / "ck"
    train("ndp", tiny_digits, out, TrainConfig(epochs=1, batch_size=10), progress=False)
    before = _files(out)

    def broken_plot(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(train_module, "plot_curves", broken_plot)
    with pytest.raises(NdpError, match="No space left on device.*nothing was written"):
        train("ndp", tiny_digits, tmp_path / "fresh", TrainConfig(epochs=1, batch_size=10),
              progress=False)
    assert not (tmp_path / "fresh").exists()
    with pytest.raises(NdpError, match="epoch 2 to.*nothing was written"):
        train("ndp", tiny_digits, out, TrainConfig(epochs=2, batch_size=20, seed=1),
              overwrite=True, progress=False)
    assert _files(out) == before  # normalization.json included: the old score still holds
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]  # no temporary left


@pytest.mark.slow
def test_a_checkpoint_changes_only_by_whole_epochs(tiny_digits, tmp_path, monkeypatch):
    import ndp_il.training.loop as train_module

    out = tmp_path / "ck"
    real_plot = train_module.plot_curves

    def fail_at_epoch_3(metrics, path, title):
        if len(metrics) == 3:
            raise RuntimeError("killed while writing")
        real_plot(metrics, path, title)

    monkeypatch.setattr(train_module, "plot_curves", fail_at_epoch_3)
    with pytest.raises(NdpError, match="epoch 3.*epoch 2 is kept"):
        train("cnn", tiny_digits, out, TrainConfig(epochs=4, batch_size=10, eval_every=1),
              progress=False)
    config = json.loads((out / "config.json").read_text())
    state = torch.load(out / "train_state.pt", weights_only=True)
    metrics = (out / "metrics.jsonl").read_text().splitlines()
    assert config["epoch"] == state["epoch"] == len(metrics) == 2
    monkeypatch.setattr(train_module, "plot_curves", real_plot)
    resumed = train("cnn", tiny_digits, out, TrainConfig(epochs=4, batch_size=10, eval_every=1),
                    resume=True, progress=False)
    full = train("cnn", tiny_digits, tmp_path / "full",
                 TrainConfig(epochs=4, batch_size=10, eval_every=1), progress=False)
    assert [m["train_loss"] for m in resumed] == pytest.approx(
        [m["train_loss"] for m in full], rel=1e-6)


@pytest.mark.slow
def test_checkpoints_are_written_at_evaluations_the_end_and_by_interval(tiny_digits, tmp_path,
                                                                        monkeypatch):
    import ndp_il.training.loop as train_module

    written = []
    real_save = train_module.save_checkpoint

    def counting_save(out, model, optimizer, payload, *args, **kwargs):
        written.append(payload["epoch"])
        real_save(out, model, optimizer, payload, *args, **kwargs)

    monkeypatch.setattr(train_module, "save_checkpoint", counting_save)
    monkeypatch.setattr(train_module, "CHECKPOINT_INTERVAL_S", float("inf"))
    metrics = train("cnn", tiny_digits, tmp_path / "a",
                    TrainConfig(epochs=5, batch_size=10, eval_every=2), progress=False)
    assert written == [2, 4, 5]  # evaluated epochs and the last one only
    assert len((tmp_path / "a" / "metrics.jsonl").read_text().splitlines()) == len(metrics) == 5
    written.clear()
    monkeypatch.setattr(train_module, "CHECKPOINT_INTERVAL_S", 0.0)
    train("cnn", tiny_digits, tmp_path / "b", TrainConfig(epochs=3, batch_size=10, eval_every=5),
          progress=False)
    assert written == [1, 2, 3]  # the interval has always passed
