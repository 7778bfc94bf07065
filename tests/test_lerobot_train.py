"""lerobot's own trainer (``lerobot-train``) accepts a state-only collected dataset as it is."""

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # every test here trains, rolls out or runs a subprocess

LEROBOT_TRAIN = Path(sys.executable).parent / "lerobot-train"


def test_act_trains_on_a_state_only_throw_dataset(tmp_path):
    env = dict(os.environ, HF_HUB_OFFLINE="1", MUJOCO_GL="egl", PYOPENGL_PLATFORM="egl")
    data = tmp_path / "throw"
    collected = subprocess.run([sys.executable, "-m", "ndp_il.cli", "collect", "--task", "throw",
                                "--episodes", "2", "--seed", "0", "--out", str(data)],
                               env=env, capture_output=True, text=True)
    assert collected.returncode == 0, collected.stderr
    # ACT before the split: "You must provide at least one image or the environment state"
    train = subprocess.run([
        str(LEROBOT_TRAIN), "--dataset.repo_id=local/throw", f"--dataset.root={data}",
        "--dataset.video_backend=pyav", "--policy.type=act", "--policy.device=cpu",
        "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1", "--policy.latent_dim=8", "--policy.chunk_size=10",
        "--policy.n_action_steps=10", f"--output_dir={tmp_path / 'act'}", "--steps=3",
        "--batch_size=4", "--num_workers=0", "--log_freq=1", "--save_checkpoint=false",
        "--wandb.enable=false", "--eval_freq=0", "--seed=0",
    ], env=env, capture_output=True, text=True, timeout=600)
    log = train.stdout + train.stderr
    assert train.returncode == 0, log[-3000:]
    losses = [float(x) for x in re.findall(r"step:\d+ .*?loss:([-\d.e+]+)", log)]
    assert len(losses) == 3 and all(math.isfinite(x) for x in losses), log[-3000:]
