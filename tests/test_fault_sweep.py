"""The fault sweep: bad inputs a careless or unlucky user tries, as a table.

Each row is (case, command line, fragment of the expected message). Every case must exit 2
with one line on stderr that holds the fragment, and must leave the workspace (datasets, a
checkpoint, an HDF5 file, reports, the shipped expert) byte for byte as it was: a hash of
every file's path and content is taken before and after. A second table covers the
environment faults (read-only and full file systems) on real tmpfs mounts where the machine
allows them, else by injecting the same OS error.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until

from ndp_il.cli import build_parser, main
from ndp_il.cli.args import iter_parsers, options_of

SHIPPED_PICK = Path(__file__).resolve().parents[1] / "ndp_il" / "experts" / "shipped" / "pick"
LONG_NAME = "n" * 300
DEEP = "/".join(["d" * 200] * 25)

CASES = [
    # --- data lost or overwritten ---------------------------------------------------------
    ("eval-out-is-a-dataset", "eval --checkpoint {ws}/ck --out {ws}/digits --no-trace",
     "is a folder; this command writes a file"),
    ("eval-out-is-the-checkpoint", "eval --checkpoint {ws}/ck --out {ws}/ck --no-trace "
     "--overwrite", "is a folder; this command writes a file"),
    ("eval-out-existing-json", "eval --checkpoint {ws}/ck --out {ws}/report.json --no-trace",
     "already exists"),
    ("eval-out-inside-checkpoint", "eval --checkpoint {ws}/ck --out {ws}/ck/r.json --no-trace",
     "inside the input"),
    ("expert-plot-existing-png", "expert plot --task pick --out {ws}/picture.png",
     "already exists"),
    ("expert-plot-onto-folder", "expert plot --task pick --out {ws}/digits --overwrite",
     "is a folder"),
    ("export-onto-its-dataset", "dataset export {ws}/digits --out {ws}/digits --overwrite",
     "is a folder; this command writes a file"),
    ("export-into-its-dataset", "dataset export {ws}/digits --out {ws}/digits/x.hdf5",
     "inside the input"),
    ("import-onto-folder-of-file", "dataset import {ws}/digits.hdf5 --out {ws} --overwrite",
     "contains the input"),
    ("import-onto-the-file", "dataset import {ws}/digits.hdf5 --out {ws}/digits.hdf5 "
     "--overwrite", "is a file; this command writes a folder"),
    ("dmp-demo-onto-a-dataset", "dmp-demo --out {ws}/digits --overwrite", "is a folder"),
    ("synth-inside-a-dataset", "synth-digits --num 3 --out {ws}/digits/inner --overwrite",
     "inside the LeRobot dataset"),
    ("synth-onto-a-file", "synth-digits --num 3 --out {ws}/report.json --overwrite",
     "is a file; this command writes a folder"),
    ("train-out-is-the-dataset", "train --model ndp --dataset {ws}/digits --out {ws}/digits "
     "--overwrite", "is the input"),
    ("train-out-inside-the-dataset", "train --model ndp --dataset {ws}/digits "
     "--out {ws}/digits/ck", "inside the input"),
    ("train-processes-epochs-0", "train --model ndp --dataset {ws}/digits --out {ws}/p2 "
     "--epochs 0 --processes 2", "argument --epochs: must be >= 1"),
    ("train-processes-bad-device", "train --model ndp --dataset {ws}/digits --out {ws}/p2 "
     "--device tpu --processes 2", "tpu"),
    ("train-processes-out-is-the-dataset", "train --model ndp --dataset {ws}/digits "
     "--out {ws}/digits --overwrite --processes 2", "is the input"),
    ("train-processes-zero", "train --model ndp --dataset {ws}/digits --out {ws}/p2 "
     "--processes 0", "--processes"),
    ("plot-into-its-dataset", "dataset plot {ws}/digits --out {ws}/digits/p.png",
     "inside the input"),
    ("compare-onto-a-checkpoint", "compare --checkpoints {ws}/ck --out {ws}/ck --overwrite",
     "is the input"),
    ("collect-into-a-checkpoint", "collect --task pick --episodes 1 --out {ws}/ck/data",
     "inside the ndp-il checkpoint"),
    ("collect-onto-a-file", "collect --task pick --episodes 1 --out {ws}/report.json "
     "--overwrite", "is a file; this command writes a folder"),
    ("demo-onto-a-file", "demo --out {ws}/picture.png --overwrite", "is a file"),
    # --- tracebacks before: now one line -------------------------------------------------
    ("train-eval-every-0", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--eval-every 0", "argument --eval-every: must be >= 1"),
    ("model-config-string", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--model-config {{\"n_basis\":\"twenty\"}}", "NDPConfig.n_basis must be an integer"),
    ("model-config-negative", "train --model cnn-dmp --dataset {ws}/digits --out {ws}/new "
     "--model-config {{\"n_basis\":-3}}", "CNNDMPConfig.n_basis must be an integer >= 1"),
    ("model-config-fraction", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--model-config {{\"n_basis\":2.5}}", "n_basis must be an integer"),
    ("model-config-no-steps", "train --model cnn --dataset {ws}/digits --out {ws}/new "
     "--model-config {{\"n_steps\":0}}", "CNNConfig.n_steps must be an integer >= 1"),
    ("model-config-tau-0", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--model-config {{\"tau\":0}}", "NDPConfig.tau must be a number > 0"),
    ("model-config-bool", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--model-config {{\"n_basis\":true}}", "n_basis must be an integer, got True"),
    ("model-config-unknown-kernel", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--model-config {{\"kernel\":\"cubic\"}}", "kernel must be one of gaussian"),
    ("model-config-not-object", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--model-config [1]", "--model-config must be a JSON object"),
    ("dmp-demo-no-steps", "dmp-demo --out {ws}/new.png --n-steps 0",
     "argument --n-steps: must be >= 1"),
    ("dmp-demo-negative-basis", "dmp-demo --out {ws}/new.png --n-basis -4",
     "argument --n-basis: must be >= 1"),
    ("dmp-demo-huge-steps", "dmp-demo --out {ws}/new.png --n-steps 100000000",
     "<= 20000, got 100000000"),
    ("dmp-demo-huge-num", "dmp-demo --out {ws}/new.png --num 1000000000", "<= 100"),
    ("out-name-too-long", "synth-digits --num 3 --out {ws}/" + LONG_NAME, "is too long"),
    ("out-path-too-long", "train --model ndp --dataset {ws}/digits --out {ws}/" + DEEP,
     "is too long"),
    ("out-under-a-file", "eval --checkpoint {ws}/ck --out {ws}/report.json/x.json --no-trace",
     "is not a folder"),
    ("resume-truncated-state", "train --model ndp --out {ws}/ck_truncated --epochs 3 --resume",
     "train_state.pt is unreadable"),
    ("collect-resume-no-info", "collect --task pick --episodes 3 --out {ws}/robot_no_info "
     "--resume", "meta/info.json is missing"),
    ("collect-resume-no-episodes", "collect --task pick --episodes 3 "
     "--out {ws}/robot_no_episodes --resume", "meta/episodes"),
    # --- bad input accepted before: now refused ------------------------------------------
    ("lr-inf", "train --model ndp --dataset {ws}/digits --out {ws}/new --lr inf",
     "argument --lr: must be a finite number"),
    ("lr-nan", "train --model ndp --dataset {ws}/digits --out {ws}/new --lr nan",
     "argument --lr: must be a finite number"),
    ("lr-zero", "train --model ndp --dataset {ws}/digits --out {ws}/new --lr 0",
     "argument --lr: must be > 0"),
    ("eval-every-negative", "train --model ndp --dataset {ws}/digits --out {ws}/new "
     "--eval-every -2", "argument --eval-every: must be >= 1"),
    ("trace-limit-negative", "eval --checkpoint {ws}/ck --trace-limit -1",
     "argument --trace-limit: must be >= 0"),
    ("stop-after-success-negative", "collect --task pick --episodes 1 --out {ws}/new "
     "--stop-after-success -7", "argument --stop-after-success: must be >= -1"),
    ("max-steps-zero", "collect --task pick --episodes 1 --out {ws}/new --max-steps 0",
     "argument --max-steps: must be >= 1"),
    ("max-steps-beyond-episode", "collect --task pick --episodes 1 --out {ws}/new "
     "--max-steps 100000", "--max-steps"),
    ("unknown-camera", "collect --task push --episodes 1 --out {ws}/new --video "
     "--camera nosuchcam", "unknown camera 'nosuchcam'"),
    ("num-beyond-the-disk", "synth-digits --num 1000000000 --out {ws}/new", "needs about"),
    ("num-zero", "synth-digits --num 0 --out {ws}/new", "argument --num: must be >= 1"),
    ("test-fraction-one", "synth-digits --num 5 --test-fraction 1 --out {ws}/new",
     "argument --test-fraction"),
    ("import-fps-zero", "dataset import {ws}/digits.hdf5 --out {ws}/new --fps 0",
     "argument --fps: must be >= 1"),
    ("train-resume-and-overwrite", "train --model ndp --out {ws}/ck --resume --overwrite",
     "--resume and --overwrite contradict each other"),
    ("collect-resume-and-overwrite", "collect --task pick --episodes 3 --out {ws}/robot "
     "--resume --overwrite", "--resume and --overwrite contradict each other"),
    ("expert-resume-and-overwrite", "expert train --task pick --steps 10 --out {ws}/new "
     "--resume --overwrite", "--resume and --overwrite contradict each other"),
    ("train-resume-model-config", "train --model ndp --out {ws}/ck --epochs 3 --resume "
     "--model-config {{\"n_basis\":20}}", "--model-config n_basis=20 contradicts the run"),
    ("train-resume-other-lr", "train --model ndp --out {ws}/ck --epochs 3 --resume --lr 0.1",
     "--lr 0.1 contradicts the run being resumed"),
    ("train-resume-other-seed", "train --model ndp --out {ws}/ck --epochs 3 --resume --seed 9",
     "--seed 9 contradicts the run being resumed"),
    ("train-resume-other-dataset", "train --model ndp --out {ws}/ck --epochs 3 --resume "
     "--dataset {ws}/robot", "--dataset"),
    ("train-resume-fewer-epochs", "train --model ndp --out {ws}/ck --epochs 1 --resume",
     "fewer than the 2 epochs"),
    ("train-resume-missing", "train --model ndp --out {ws}/nothing --resume",
     "cannot resume: {ws}/nothing does not exist"),
    ("collect-resume-other-seed", "collect --task pick --episodes 3 --out {ws}/robot --resume "
     "--seed 5", "--seed 5 contradicts"),
    ("collect-resume-only-success", "collect --task pick --episodes 3 --out {ws}/robot "
     "--resume --only-success", "--only-success"),
    ("collect-resume-other-max-steps", "collect --task pick --episodes 3 --out {ws}/robot "
     "--resume --max-steps 7", "--max-steps 7 contradicts"),
    ("collect-resume-invalid-dataset", "collect --task pick --episodes 3 "
     "--out {ws}/robot_truncated --resume", "robot_truncated"),
    ("collect-resume-other-task", "collect --task throw --episodes 3 --out {ws}/robot "
     "--resume", "'pick'"),
    ("unknown-model", "train --model transformer --dataset {ws}/digits --out {ws}/new",
     "unknown model 'transformer'"),
    ("unknown-task", "collect --task juggle --out {ws}/new", "unknown task 'juggle'"),
    ("digit-model-on-robot-dataset", "train --model cnn --dataset {ws}/robot --out {ws}/new",
     "model 'cnn' with image inputs needs a dataset with a camera stream"),
    ("robot-model-on-digits", "train --model mlp --dataset {ws}/digits --out {ws}/new",
     "model 'mlp' cannot use a digits dataset"),
    ("train-robot-truncated", "train --model mlp --dataset {ws}/robot_truncated "
     "--out {ws}/new", "robot_truncated"),
    ("train-robot-no-info", "train --model ndp --dataset {ws}/robot_no_info --out {ws}/new",
     "no meta/info.json"),
    ("robot-policy-k-zero", "train --model ndp --dataset {ws}/robot --out {ws}/new "
     "--model-config {{\"k\":0}}", "NDPPolicyConfig.k must be an integer >= 1"),
    # --- a failed overwrite destroys nothing; outputs the user owns are not deleted -------
    ("collect-overwrite-gives-up", "collect --task pick --episodes 1 --out {ws}/robot "
     "--overwrite --only-success --max-steps 1", "the existing {ws}/robot is kept"),
    ("eval-video-overwrite-user-folder", "eval --checkpoint {ws}/robot_ck --episodes 1 "
     "--video {ws}/videos --overwrite", "holds files ndp-il did not write (notes.txt)"),
    ("demo-overwrite-user-folder", "demo --out {ws}/videos --overwrite",
     "holds files ndp-il did not write (notes.txt)"),
    ("eval-out-is-video", "eval --checkpoint {ws}/robot_ck --out {ws}/same --video {ws}/same",
     "--out {ws}/same is --video {ws}/same"),
    ("eval-out-inside-video", "eval --checkpoint {ws}/robot_ck --out {ws}/v/r.json "
     "--video {ws}/v", "overlaps --video"),
    # --- report: settings of a grid, and --grid through the output guard ------------------
    ("report-rerun-other-episodes", "report --grid {ws}/grid --demos {ws}/demos --no-run "
     "--episodes 50", "--episodes 50 contradicts the grid"),
    ("report-rerun-other-eval-seed", "report --grid {ws}/grid --demos {ws}/demos --no-run "
     "--eval-seed 2000000", "--eval-seed 2000000 contradicts the grid"),
    ("report-rerun-other-demo-episodes", "report --grid {ws}/grid --demos {ws}/demos --no-run "
     "--demo-episodes 30", "--demo-episodes 30 contradicts the grid"),
    ("report-rerun-other-epochs", "report --grid {ws}/grid --demos {ws}/demos --no-run "
     "--epochs 5", "--epochs 5 contradicts the grid"),
    ("report-grid-inside-a-dataset", "report --grid {ws}/robot/grid --no-run",
     "inside the LeRobot dataset"),
    ("report-grid-is-a-dataset", "report --grid {ws}/robot --no-run", "is a dataset"),
    ("report-grid-empty", "report --grid '' --no-run", "--grid is empty"),
    # --- what a command reports is what is on disk ----------------------------------------
    ("compare-one-checkpoint-twice", "compare --checkpoints {ws}/ck {ws}/ck/ --out {ws}/cmp",
     "names {ws}/ck twice"),
    ("compare-a-robot-checkpoint", "compare --checkpoints {ws}/robot_ck --out {ws}/cmp",
     "is a robot policy"),
    ("eval-robot-options-on-digits", "eval --checkpoint {ws}/ck --episodes 5 --task pick",
     "--task, --episodes are for robot checkpoints"),
    ("eval-dataset-on-robot", "eval --checkpoint {ws}/robot_ck --dataset {ws}/digits",
     "--dataset is for digit checkpoints"),
    ("eval-trace-limit-on-robot", "eval --checkpoint {ws}/robot_ck --trace-limit 3",
     "--trace-limit is for digit checkpoints"),
    # --- messages name the real problem ---------------------------------------------------
    ("synth-into-proc", "synth-digits --num 3 --out /proc/ndp-il-x",
     "/proc is not a folder files can be written in"),
    ("eval-digits-dataset-gone", "eval --checkpoint {ws}/ck_moved --no-trace",
     "was trained on the dataset {ws}/gone, which is gone; pass --dataset"),
    ("train-missing-dataset", "train --model ndp --dataset {ws}/nothing --out {ws}/new",
     "dataset {ws}/nothing does not exist"),
    ("eval-missing-checkpoint", "eval --checkpoint {ws}/nothing",
     "checkpoint {ws}/nothing does not exist"),
    ("eval-malformed-checkpoint", "eval --checkpoint {ws}/ck_bad_json",
     "config.json is not valid JSON"),
    ("info-video-file-missing", "dataset info {ws}/robot_camera_no_video",
     "video file videos/observation.images.side/chunk-000/file-000.mp4 is missing"),
    ("info-data-file-missing", "dataset info {ws}/robot_no_data",
     "data file data/chunk-000/file-000.parquet is missing"),
    ("stats-recompute-nowhere", "dataset stats {ws}/robot --recompute",
     "--recompute needs --out NEW"),
    ("stats-in-place-and-out", "dataset stats {ws}/robot --recompute --in-place "
     "--out {ws}/new", "--in-place contradicts"),
    ("stats-out-into-its-dataset", "dataset stats {ws}/robot --recompute "
     "--out {ws}/robot/copy", "inside the input"),
    # --- failed imports and exports leave nothing; data stay what they claim --------------
    ("import-no-actions", "dataset import {ws}/no_actions.hdf5 --out {ws}/new",
     "demo_1 has no 'actions'"),
    ("import-zero-length-demo", "dataset import {ws}/zero_length.hdf5 --out {ws}/new",
     "demo_1 has no frames"),
    ("import-wrong-action-size", "dataset import {ws}/action_size.hdf5 --out {ws}/new",
     "actions has per-frame shape (5,), expected (3,)"),
    ("import-nan-in-a-demo", "dataset import {ws}/nan_demo.hdf5 --out {ws}/new",
     "demo_2: actions contains NaN or inf"),
    ("import-overwrite-fails", "dataset import {ws}/nan_demo.hdf5 --out {ws}/digits "
     "--overwrite", "contains NaN or inf"),
    ("export-nan-action", "dataset export {ws}/robot_nan_action --out {ws}/x.hdf5",
     "feature 'action' contains NaN or inf"),
    ("import-task-contradicts-env", "dataset import {ws}/digits.hdf5 --out {ws}/new "
     "--task pick", "env metadata names task pen_tracer, not pick"),
    ("import-robot-as-push", "dataset import {ws}/robot.hdf5 --out {ws}/new --task push",
     "names task pick (ndp_il/Pick-v0), not push"),
    # --- parallel and sharded collection, merges --------------------------------------------
    ("collect-shard-of-zero", "collect --task pick --episodes 2 --out {ws}/new --shard 0/0",
     "the number of shards must be at least 1"),
    ("collect-shard-beyond-count", "collect --task pick --episodes 2 --out {ws}/new "
     "--shard 3/2", "the shard index must be below 2"),
    ("collect-shard-not-i-of-n", "collect --task pick --episodes 2 --out {ws}/new "
     "--shard a/b", "--shard must be I/N"),
    ("collect-shard-too-few-episodes", "collect --task pick --episodes 1 --out {ws}/new "
     "--shard 0/2", "needs --episodes of at least 2"),
    ("collect-workers-zero", "collect --task pick --episodes 1 --out {ws}/new --workers 0",
     "argument --workers: must be >= 1"),
    ("collect-resume-as-a-shard", "collect --task pick --out {ws}/robot --resume --shard 0/2",
     "--shard 0/2 contradicts the collection being resumed (not a shard)"),
    ("merge-one-dataset", "dataset merge {ws}/robot --out {ws}/new",
     "give at least two datasets to merge"),
    ("merge-one-dataset-twice", "dataset merge {ws}/robot {ws}/robot/ --out {ws}/new",
     "name {ws}/robot twice"),
    ("merge-overlapping-seeds", "dataset merge {ws}/robot {ws}/robot_copy --out {ws}/new",
     "overlap: a merge needs disjoint seed ranges"),
    ("merge-state-and-camera", "dataset merge {ws}/robot {ws}/robot_camera --out {ws}/new",
     "has no camera stream but {ws}/robot_camera camera side as video"),
    ("merge-a-digit-dataset", "dataset merge {ws}/digits {ws}/robot --out {ws}/new",
     "{ws}/digits is a digit-writing dataset, not robot demonstrations; only collected robot "
     "datasets merge"),
    ("merge-task-contradicts-features", "dataset merge {ws}/robot {ws}/robot_task_push "
     "--out {ws}/new", "meta/ndp_il.json names task push, but the features are not push's"),
    ("merge-an-invalid-dataset", "dataset merge {ws}/robot {ws}/robot_truncated "
     "--out {ws}/new", "robot_truncated is not a valid dataset"),
    ("merge-a-missing-dataset", "dataset merge {ws}/robot {ws}/nothing --out {ws}/new",
     "dataset {ws}/nothing does not exist"),
    # --- records checked against what they describe ---------------------------------------
    ("import-env-contradicts-features", "dataset import {ws}/robot_as_push.hdf5 "
     "--out {ws}/new", "names task push (ndp_il/Push-v0), but its features are not push's: "
     "observation.state has shape (29,), push's has (8,)"),
    ("report-digit-demos", "report --grid {ws}/new --demos {ws}/digit_demos --tasks pick "
     "--models mlp --train-seeds 0 --no-progress", "{ws}/digit_demos/pick is a digit-writing "
     "dataset, not robot demonstrations of task pick; use another --demos folder"),
    ("report-other-task-demos", "report --grid {ws}/new --demos {ws}/push_demos --tasks pick "
     "--models mlp --train-seeds 0 --no-progress", "holds robot demonstrations of task push, "
     "not pick"),
    ("collect-action-noise-huge", "collect --task pick --episodes 1 --out {ws}/new "
     "--action-noise 1e9", "--action-noise scale 1e+09 is above 1: actions live in [-1, 1]"),
    ("expert-warm-noise-huge", "expert train --task pick --steps 10 --out {ws}/new "
     "--warm-noise 5", "argument --warm-noise: must be >= 0 and <= 1, got 5"),
    ("dagger-resume-fewer-rounds", "dagger --model mlp --task pick --out {ws}/dagger_run "
     "--rounds 1 --resume", "--rounds 1 is fewer than the 2 rounds {ws}/dagger_run already "
     "holds (round 2 is its result); pass --rounds 2 or more"),
    ("dagger-resume-no-record", "dagger --model mlp --task pick --out {ws}/videos --resume",
     "dagger.json is missing"),
    ("collect-resume-video-on-state", "collect --task pick --episodes 3 --out {ws}/robot "
     "--resume --video", "--video contradicts the collection being resumed: {ws}/robot was "
     "collected without video"),
    ("collect-resume-camera-on-state", "collect --task pick --episodes 3 --out {ws}/robot "
     "--resume --camera side", "--camera contradicts the collection being resumed"),
    ("merge-onto-a-source", "dataset merge {ws}/robot {ws}/robot_camera --out {ws}/robot "
     "--overwrite", "is the input"),
    ("merge-into-a-source", "dataset merge {ws}/robot {ws}/robot_camera "
     "--out {ws}/robot/merged", "inside the input"),
]

# `dataset validate` reports on stdout: problems exit 1, warnings alone exit 0
VALIDATE_CASES = [
    ("validate-fps-0", "{ws}/robot_fps0", 1, "fps = 0 is not a positive integer"),
    ("validate-fps-text", "{ws}/robot_fps_text", 1, "fps = 'twenty' is not a positive integer"),
    ("validate-chunks-size-0", "{ws}/robot_chunks0", 1,
     "chunks_size = 0 is not a positive integer"),
    ("validate-negative-total", "{ws}/robot_negative_frames", 1,
     "total_frames = -1 is not a count"),
    ("validate-video-file-missing", "{ws}/robot_camera_no_video", 1,
     "video file videos/observation.images.side/chunk-000/file-000.mp4 is missing "
     "(episodes 0..1)"),
    ("validate-lerobot-image-stats", "{ws}/lerobot_written", 0,
     "'observation.images.cam' image statistics are implausible"),
    ("validate-task-contradicts-features", "{ws}/robot_task_push", 1,
     "meta/ndp_il.json names task push, but the features are not push's: observation.state "
     "has shape (29,), push's has (8,)"),
]


def tree_hash(*roots: Path) -> str:
    """Hash of every path (files, folders, symlinks) and file content under ``roots``."""
    digest = hashlib.sha256()
    for root in roots:
        for path in sorted([root, *root.rglob("*")]):
            digest.update(str(path.relative_to(root.parent)).encode())
            if path.is_file() and not path.is_symlink():
                digest.update(path.read_bytes())
    return digest.hexdigest()


def one_line_error(capsys, argv: list[str]) -> tuple[int, list[str]]:
    code = main(argv)
    err = capsys.readouterr().err.replace("\r", "\n")
    return code, [line for line in err.splitlines() if line.strip() and "%|" not in line]


@pytest.fixture(scope="module")
def workspace(tiny_digits, tiny_checkpoints, tmp_path_factory):
    """Datasets, a checkpoint, an HDF5 file and reports that no refused command may touch."""
    from ndp_il.collection.collect import collect
    from ndp_il.data.hdf5 import export_hdf5
    from ndp_il.experts import load_expert

    ws = tmp_path_factory.mktemp("sweep") / "ws"
    ws.mkdir()
    shutil.copytree(tiny_digits, ws / "digits")
    shutil.copytree(tiny_checkpoints["ndp"], ws / "ck")
    config = json.loads((ws / "ck" / "config.json").read_text())
    config["dataset"] = str(ws / "digits")
    (ws / "ck" / "config.json").write_text(json.dumps(config, indent=2))
    shutil.copytree(ws / "ck", ws / "ck_truncated")
    state = ws / "ck_truncated" / "train_state.pt"
    state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])
    export_hdf5(ws / "digits", ws / "digits.hdf5")
    (ws / "report.json").write_text('{"kept": true}\n')
    (ws / "picture.png").write_bytes(b"\x89PNG not really")
    collect("pick", ws / "robot", 2, load_expert("pick").act, seed=3, progress=False)
    from ndp_il.training.config import TrainConfig
    from ndp_il.training.loop import train

    train("mlp", ws / "robot", ws / "robot_ck", TrainConfig(epochs=1), progress=False)
    (ws / "videos").mkdir()
    (ws / "videos" / "notes.txt").write_text("the user's own notes\n")
    shutil.copytree(ws / "ck", ws / "ck_moved")
    moved = json.loads((ws / "ck_moved" / "config.json").read_text())
    moved.update(dataset=str(ws / "gone"), dataset_relative="../gone")
    (ws / "ck_moved" / "config.json").write_text(json.dumps(moved))
    shutil.copytree(ws / "ck", ws / "ck_bad_json")
    (ws / "ck_bad_json" / "config.json").write_text("{not json")
    _damaged_copies(ws)
    (ws / "grid").mkdir()
    (ws / "grid" / "grid.json").write_text(json.dumps({
        "demos": os.path.realpath(ws / "demos"), "demo_episodes": 100, "demo_seed": 0,
        "episodes": 100, "eval_seed": 1_000_000, "epochs": 71, "batch_size": 100}))
    for name in ("robot_no_info", "robot_no_episodes", "robot_truncated", "robot_copy"):
        shutil.copytree(ws / "robot", ws / name)
    (ws / "robot_no_info" / "meta" / "info.json").unlink()
    shutil.rmtree(ws / "robot_no_episodes" / "meta" / "episodes")
    data = next((ws / "robot_truncated" / "data").rglob("*.parquet"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 3])
    _contradicting_records(ws)
    return ws


def _contradicting_records(ws: Path) -> None:
    """Records that say something else than what they describe (cheap copies and edits)."""
    import h5py

    from ndp_il.studies.dagger import DaggerSettings

    shutil.copytree(ws / "robot", ws / "robot_task_push")  # says push over pick's data
    meta = json.loads((ws / "robot_task_push/meta/ndp_il.json").read_text())
    (ws / "robot_task_push/meta/ndp_il.json").write_text(json.dumps({**meta, "task": "push"}))
    shutil.copytree(ws / "robot_task_push", ws / "push_demos" / "pick")
    shutil.copy(ws / "robot.hdf5", ws / "robot_as_push.hdf5")
    with h5py.File(ws / "robot_as_push.hdf5", "a") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
        env_args["env_name"] = "ndp_il/Push-v0"
        env_args["lerobot"]["ndp_il_meta"]["task"] = "push"
        f["data"].attrs["env_args"] = json.dumps(env_args)
    shutil.copytree(ws / "digits", ws / "digit_demos" / "pick")
    (ws / "dagger_run").mkdir()  # a finished 2-round run's record (its folders are not read)
    settings = asdict(DaggerSettings(model="mlp", task="pick", rounds=2))
    (ws / "dagger_run" / "dagger.json").write_text(json.dumps(
        {"settings": settings, "rounds": [{"round": k} for k in range(3)],
         "final_checkpoint": "round_002"}))


def _damaged_copies(ws: Path) -> None:
    """Datasets and files that other tools (or accidents) could leave, for the sweep."""
    from test_dataset_stats import write_with_lerobot
    from test_hdf5 import with_bad_value
    from test_hdf5_faults import write_demos

    from ndp_il.collection.collect import collect
    from ndp_il.data.hdf5 import export_hdf5
    from ndp_il.experts import load_expert

    for name, key, value in (("robot_fps0", "fps", 0), ("robot_fps_text", "fps", "twenty"),
                             ("robot_chunks0", "chunks_size", 0),
                             ("robot_negative_frames", "total_frames", -1)):
        shutil.copytree(ws / "robot", ws / name)
        info = json.loads((ws / name / "meta/info.json").read_text())
        info[key] = value
        (ws / name / "meta/info.json").write_text(json.dumps(info, indent=4))
    collect("pick", ws / "robot_camera", 2, load_expert("pick").act, seed=3, video=True,
            max_steps=10, progress=False)
    shutil.copytree(ws / "robot_camera", ws / "robot_camera_no_video")
    (ws / "robot_camera_no_video/videos/observation.images.side/chunk-000/file-000.mp4").unlink()
    shutil.copytree(ws / "robot", ws / "robot_no_data")
    (ws / "robot_no_data/data/chunk-000/file-000.parquet").unlink()
    write_with_lerobot(ws / "lerobot_written")
    for damage in ("no-actions", "zero-length", "action-size", "nan"):
        write_demos(ws / f"{damage.replace('-', '_')}.hdf5", damage)
    (ws / "nan.hdf5").rename(ws / "nan_demo.hdf5")
    with_bad_value(ws / "robot", ws / "robot_nan_action", "action", 53, np.nan)
    export_hdf5(ws / "robot", ws / "robot.hdf5")


@pytest.mark.slow
@pytest.mark.parametrize("case,path,status,fragment", VALIDATE_CASES,
                         ids=[c[0] for c in VALIDATE_CASES])
def test_validate_reports_what_is_on_disk(capsys, workspace, case, path, status, fragment):
    before = tree_hash(workspace)
    code = main(["dataset", "validate", path.format(ws=workspace)])
    captured = capsys.readouterr()
    assert code == status, (case, captured.out)
    assert fragment in captured.out, (case, captured.out)
    assert captured.err.strip() == "", captured.err
    assert tree_hash(workspace) == before


@pytest.mark.slow
@pytest.mark.parametrize("case,command,fragment", CASES, ids=[c[0] for c in CASES])
def test_sweep_case(capsys, workspace, case, command, fragment):
    ws = str(workspace)
    argv = ["" if a == "''" else a for a in command.format(ws=ws).split()]
    before = tree_hash(workspace, SHIPPED_PICK)
    code, lines = one_line_error(capsys, argv)
    assert code == 2, (case, lines)
    assert len(lines) == 1, (case, lines)
    assert fragment.format(ws=ws) in lines[0], (case, lines[0])
    assert tree_hash(workspace, SHIPPED_PICK) == before, f"{case} changed files on disk"


def test_sweep_has_every_case_once():
    names = [c[0] for c in CASES]
    assert len(names) == len(set(names))
    assert len(CASES) >= 95


@pytest.mark.parametrize("command", [" ".join(path) for path, _ in iter_parsers(build_parser())])
def test_every_command_refuses_a_negative_seed(capsys, command):
    code, lines = one_line_error(capsys, [*command.split(), "--seed", "-1"])
    assert code == 2 and len(lines) == 1, lines
    assert "argument --seed: must be from 0 to" in lines[0]


# required arguments of every command that writes --out, with {ws} for the workspace
OUTPUT_COMMANDS = {
    "dmp-demo": "",
    "synth-digits": "--num 3",
    "train": "--model ndp --dataset {ws}/digits",
    "eval": "--checkpoint {ws}/ck --no-trace",
    "compare": "--checkpoints {ws}/ck",
    "demo": "",
    "collect": "--task pick --episodes 1",
    "dataset plot": "{ws}/digits",
    "dataset export": "{ws}/digits",
    "dataset import": "{ws}/digits.hdf5",
    "dataset stats": "{ws}/robot --recompute",
    "dataset merge": "{ws}/robot {ws}/robot_camera",
    "dagger": "--model mlp --task pick",
    "expert train": "--task pick --steps 10",
    "expert plot": "--task pick",
    "expert eval": "--task pick --episodes 1",
    "rl train": "--task throw --algo ndp --steps 10",
}


def test_every_out_goes_through_the_guarded_output_path(capsys, workspace):
    """A command that declares --out without add_output (the guard) fails here."""
    writers = {" ".join(path): parser for path, parser in iter_parsers(build_parser())
               if "--out" in options_of(parser)}
    assert set(writers) == set(OUTPUT_COMMANDS), "add the new command to OUTPUT_COMMANDS"
    before = tree_hash(workspace)
    for command, parser in writers.items():
        spec = parser.get_default("output_spec")
        assert spec is not None and spec.kind in ("file", "folder"), command
        assert "--overwrite" in options_of(parser), command
        taken = workspace / ("report.json" if spec.kind == "file" else "digits")
        argv = [*command.split(), *OUTPUT_COMMANDS[command].format(ws=workspace).split(),
                "--out", str(taken)]
        code, lines = one_line_error(capsys, argv)
        assert code == 2 and len(lines) == 1 and "already exists" in lines[0], (command, lines)
    assert tree_hash(workspace) == before


@pytest.mark.slow
def test_a_closed_stdout_is_one_line(workspace):
    read_end, write_end = os.pipe()
    os.close(read_end)  # like `| head -1` having exited
    result = subprocess.run([sys.executable, "-m", "ndp_il.cli", "dataset", "info",
                             str(workspace / "digits")], stdout=write_end,
                            stderr=subprocess.PIPE, text=True)
    os.close(write_end)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "broken pipe" in lines[0], result.stderr


# --- environment faults: read-only and full file systems --------------------------------
FS_CASES = [
    ("read-only", "synth-digits --num 3 --out {fs}/digits", "read-only file system"),
    ("read-only", "dmp-demo --out {fs}/demo.png", "read-only file system"),
    ("read-only", "eval --checkpoint {ws}/ck --no-trace --out {fs}/r.json",
     "read-only file system"),
    ("read-only", "train --model ndp --dataset {ws}/digits --out {fs}/ck --epochs 1",
     "read-only file system"),
    ("full", "synth-digits --num 6 --out {fs}/digits", "No space left on device"),
    ("full", "train --model ndp --dataset {ws}/digits --out {fs}/ck --epochs 2",
     "No space left on device"),
    ("full", "dataset export {ws}/digits --out {fs}/d.hdf5", "No space left on device"),
    ("full", "dataset import {ws}/digits.hdf5 --out {fs}/back", "No space left on device"),
    ("full", "dmp-demo --out {fs}/demo.png", "No space left on device"),
]


@pytest.mark.slow
@pytest.mark.parametrize("kind,command,fragment", FS_CASES,
                         ids=[f"{c[0]}-{'-'.join(c[1].split()[:2])}" for c in FS_CASES])
def test_file_system_faults_are_one_line(capsys, workspace, small_filesystem, monkeypatch,
                                         tmp_path, kind, command, fragment):
    fs = small_filesystem(64 if kind == "read-only" else 160, read_only=kind == "read-only")
    if fs is None:  # cannot mount here: inject the error the kernel would give
        fs = tmp_path / "fs"
        fs.mkdir()
        if kind == "read-only":
            real = os.statvfs

            class ReadOnly:
                f_flag = os.ST_RDONLY

            monkeypatch.setattr(os, "statvfs", lambda p: ReadOnly() if str(p).startswith(
                str(fs)) else real(p))
        else:
            import ndp_il.core.atomic as atomic

            real_replace = atomic.os.replace

            def full(src, dst, *args, **kwargs):
                if str(dst).startswith(str(fs)):
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))
                return real_replace(src, dst, *args, **kwargs)

            monkeypatch.setattr(atomic.os, "replace", full)
    before = tree_hash(workspace)
    code, lines = one_line_error(capsys, command.format(ws=workspace, fs=fs).split())
    assert code == 2 and len(lines) == 1, lines
    assert fragment in lines[0], lines[0]
    assert tree_hash(workspace) == before
    assert [p.name for p in fs.iterdir()] == [], "a failed write left files behind"


# --- signals, concurrent writers and the working folder ----------------------------------
def _default_sigint() -> None:
    """In the child: Ctrl-C as in a terminal, even when the test runner ignores SIGINT (a
    background job, a pytest-xdist worker), so that Python turns it into KeyboardInterrupt."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _cli_process(*args: str, cwd=None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "ndp_il.cli", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)


def _wait_for_temporary(parent: Path, name: str, process: subprocess.Popen,
                        timeout: float = 120.0) -> Path:
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = [p for p in parent.glob(f".{name}.ndp-*.tmp") if (p / name).exists()]
        if found:
            return found[0]
        assert process.poll() is None, process.communicate()
        time.sleep(0.2)
    raise AssertionError(f"no temporary of {name} appeared")


def _flushed_episodes(dataset: Path) -> int:
    """Episodes of ``dataset`` as of its last flush (0 while it has none or none is readable)."""
    try:
        return int(json.loads((dataset / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError):
        return 0


def _stderr_lines(text: str) -> list[str]:
    return [line for line in text.replace("\r", "\n").splitlines()
            if line.strip() and "%|" not in line]


@pytest.mark.slow
@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGKILL"])
def test_a_stopped_collect_overwrite_keeps_the_old_dataset(workspace, tmp_path, signal_name):
    import signal

    from ndp_il.core.atomic import wait_for_output

    out = tmp_path / "robot"
    shutil.copytree(workspace / "robot", out)
    before = tree_hash(out)
    process = _cli_process("collect", "--task", "pick", "--episodes", "500", "--out", str(out),
                           "--overwrite", "--seed", "40")
    temporary = _wait_for_temporary(tmp_path, "robot", process)
    # into the loop: episodes of the new collection exist (its first flush is on disk)
    wait_until(lambda: _flushed_episodes(temporary / "robot") > 0, 120,
               "the new collection flushed its first episodes", process)
    process.send_signal(getattr(signal, signal_name))
    _, err = process.communicate(timeout=120)
    assert tree_hash(out) == before, "the old dataset changed"
    if signal_name == "SIGINT":
        assert process.returncode == 130
        lines = _stderr_lines(err)
        assert len(lines) == 1 and "interrupted" in lines[0] and "is kept" in lines[0], err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["robot"]
    else:  # nothing can clean up after SIGKILL: the next write of the output does
        assert process.returncode == -signal.SIGKILL
        # the background writer flushes what it was sent, then ends (and frees the output)
        assert wait_for_output(out, 120), "the killed collection's dataset writer never ended"
        assert main(["collect", "--task", "pick", "--episodes", "1", "--max-steps", "3",
                     "--out", str(out), "--overwrite", "--seed", "9"]) == 0
        assert sorted(p.name for p in tmp_path.iterdir()) == ["robot"]
        assert json.loads((out / "meta/ndp_il.json").read_text())["episode_seeds"] == [9]


@pytest.mark.slow
@pytest.mark.parametrize("signal_name", ["SIGTERM", "SIGKILL"])
def test_a_signal_ends_eval_workers_quietly(workspace, tmp_path, signal_name):
    import signal

    video = tmp_path / "video"
    process = _cli_process("eval", "--checkpoint", str(workspace / "robot_ck"), "--episodes",
                           "400", "--workers", "2", "--video", str(video), "--video-episodes",
                           "1")
    temporary = _wait_for_temporary(tmp_path, "video", process)
    # the spawned workers are up (the pool waits for all of them before the first episode)
    # and running episodes: the first episode's video is written
    wait_until(lambda: any((temporary / "video").glob("episode_*.mp4")), 180,
               "a worker wrote the first episode's video", process)
    process.send_signal(getattr(signal, signal_name))
    _, err = process.communicate(timeout=120)  # returns once every worker closed stderr
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    if signal_name == "SIGTERM":
        assert process.returncode == 130
        lines = _stderr_lines(err)
        assert len(lines) == 1 and "interrupted: stopped by SIGTERM" in lines[0], err
        assert list(tmp_path.iterdir()) == []
    else:
        assert process.returncode == -signal.SIGKILL


@pytest.mark.slow
def test_two_writers_of_one_output_are_refused(workspace, tmp_path, capsys):
    from ndp_il.core.atomic import lock_output, lock_path

    out = tmp_path / "robot"
    shutil.copytree(workspace / "robot", out)
    before = tree_hash(out)
    with lock_output(out):  # as a first `collect --resume` holds it
        code, lines = one_line_error(capsys, ["collect", "--task", "pick", "--episodes", "3",
                                              "--out", str(out), "--resume"])
    assert code == 2 and len(lines) == 1, lines
    assert "is being written by ndp-il pid" in lines[0]
    assert tree_hash(out) == before
    holder = _cli_process("collect", "--task", "pick", "--episodes", "400", "--out", str(out),
                          "--resume")  # a real second process holds it now
    try:
        import time

        deadline = time.monotonic() + 60
        while lock_path(out).read_text() != f"ndp-il pid {holder.pid}":
            assert time.monotonic() < deadline and holder.poll() is None
            time.sleep(0.2)
        code, lines = one_line_error(capsys, ["collect", "--task", "pick", "--episodes", "3",
                                              "--out", str(out), "--resume"])
        assert code == 2 and len(lines) == 1 and f"pid {holder.pid}" in lines[0], lines
    finally:
        holder.kill()
        holder.communicate()


def test_a_folder_named_like_the_task_is_not_taken_for_the_expert(workspace, tmp_path,
                                                                  monkeypatch):
    (tmp_path / "pick").mkdir()  # e.g. inside a grid, which holds pick/
    (tmp_path / "pick" / "mine.txt").write_text("not an expert")
    monkeypatch.chdir(tmp_path)
    assert main(["collect", "--task", "pick", "--episodes", "1", "--max-steps", "2",
                 "--out", "demo_pick"]) == 0
    meta = json.loads((tmp_path / "demo_pick" / "meta/ndp_il.json").read_text())
    assert meta["policy"] == "shipped" and meta["episode_seeds"] == [0]


@pytest.mark.slow
def test_missing_inputs_are_reported_before_torch_loads(workspace):
    probe = ("import sys; from ndp_il.cli import main; code = main(sys.argv[1:]); "
             "print('torch' in sys.modules, 'lerobot' in sys.modules, code)")
    cases = [["train", "--model", "ndp", "--dataset", str(workspace / "nothing"), "--out",
              str(workspace / "new")],
             ["train", "--model", "ndp", "--dataset", str(workspace / "robot_no_info"),
              "--out", str(workspace / "new")],
             ["eval", "--checkpoint", str(workspace / "nothing")],
             ["eval", "--checkpoint", str(workspace / "ck_bad_json")],
             ["eval", "--checkpoint", str(workspace / "ck"), "--episodes", "3"],
             ["compare", "--checkpoints", str(workspace / "ck"), str(workspace / "ck"),
              "--out", str(workspace / "cmp")],
             ["collect", "--task", "pick", "--out", str(workspace / "robot_no_info"),
              "--resume"]]
    for argv in cases:
        result = subprocess.run([sys.executable, "-c", probe, *argv], capture_output=True,
                                text=True)
        assert result.stdout.split() == ["False", "False", "2"], (argv, result.stdout,
                                                                  result.stderr)
        assert len(_stderr_lines(result.stderr)) == 1, result.stderr


def test_eval_out_on_a_full_disk_leaves_no_temporary(capsys, workspace, small_filesystem,
                                                     monkeypatch, tmp_path):
    fs = small_filesystem(64)
    if fs is not None:  # fill the tmpfs to the last block
        descriptor = os.open(fs / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(descriptor, b"x" * 4096)
        except OSError:
            pass
        finally:
            os.close(descriptor)
    else:  # cannot mount here: the disk is full when owner.json is written
        fs = tmp_path / "fs"
        fs.mkdir()
        real = Path.write_text

        def full(path, *args, **kwargs):
            if path.name == "owner.json" and str(path).startswith(str(fs)):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            return real(path, *args, **kwargs)

        monkeypatch.setattr(Path, "write_text", full)
        (fs / "filler").write_bytes(b"")
    code, lines = one_line_error(capsys, ["eval", "--checkpoint", str(workspace / "ck"),
                                          "--no-trace", "--out", str(fs / "r.json")])
    assert code == 2 and len(lines) == 1 and "No space left on device" in lines[0], lines
    assert [p.name for p in fs.iterdir()] == ["filler"], "a failed write left a temporary"
