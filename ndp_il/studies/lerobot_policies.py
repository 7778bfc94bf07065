"""NDP beside LeRobot's own policies: NDP (the plugin), ACT and Diffusion Policy, one trainer.

What it measures: on Table 1's sets of 100 demonstrations, each policy is trained by LeRobot's
own ``lerobot-train`` on the same dataset (NDP through the ``--policy.type=ndp`` plugin) for
the same number of epochs as Table 1, with 3 training seeds, and scored by ``lerobot-eval
--env.type=ndp_il`` on the same evaluation episodes (episode ``j`` resets with seed
``eval_seed + j``, 1,000,000 + j by default, as Table 1's), with the task's success rule. The
report puts the success rates (mean +- std over the finished seeds, each seed's rate with its
Wilson 95 % interval) beside Table 1's NN and NDP, read from the committed
``docs/results/table1.json``, with each run's budget: epochs, steps, batch, parameters,
training wall time and seconds per step, evaluation wall time.

Decisions:

- **Setups** (:data:`SETUPS`) are named by what they are. ``throw``, ``pick`` and ``push``
  are from the state: ``observation.state`` and ``observation.environment_state`` for every
  policy, Table 1's inputs. ``pick-camera`` is Pick from its ``side`` camera (320 x 240
  frames) with the robot's own state but not the cube's position: ACT and Diffusion get
  ``--policy.input_features`` without ``observation.environment_state``; NDP's image model
  reads only the robot's entries of ``s`` by construction (as Table 1's camera NDP) and
  resizes the frame to 64 x 64. The default is the state comparison (throw, pick, push); a
  camera run costs an order of magnitude more per step on a CPU and is given by name.
- **Data.** The state sets are Table 1's (``<demos>/<task>``), collected by
  :func:`ndp_il.studies.table1.collect_command` when missing (``ndp-il collect --task TASK
  --episodes 100 --seed 0 --only-success``); the camera set is the same command with
  ``--video`` into ``<camera-demos>/pick``. A dataset found on disk must hold the same episodes
  (task, count, first seed, only-success, camera), else the run is refused in one line.
- **Budget in epochs** (``--epochs``, default 71: Table 1's). A run's steps are
  ``ceil(epochs x total_frames / batch)``, ``total_frames`` from the dataset's
  ``meta/info.json``: LeRobot draws one frame per sample (with its action chunk or
  observation window), so an epoch is ``total_frames`` samples, the unit of Table 1's
  epochs. LeRobot trains on every episode, ``ndp-il train`` on the 90 % it does not hold out
  for its validation loss, so the same epochs are slightly more samples here. ``lerobot-train``
  computes no validation loss (its only evaluation is environment rollouts), so "until the
  validation loss flattens" cannot be judged from it: each run reports the first and last
  logged training loss instead, and a longer budget is another ``--epochs`` in another
  ``--out``. ``--steps`` overrides the steps of some or all runs.
- **Batches** (:data:`DEFAULT_BATCH`, ``--batch-size`` overrides). NDP from the state: 100,
  Table 1's batch. ACT and Diffusion from the state: 32, the batch the earlier fixed budgets
  were sized at, four times ``lerobot-train``'s default 8; on a CPU LeRobot's per-sample
  loading dominates a step, so the cost of an epoch barely depends on the batch, and 32 gives
  these policies, whose recipes train for many more updates than NDP's, about three times as
  many updates per epoch as 100 would. From the camera the batches are the earlier camera
  runs' (NDP 32, ACT 8, Diffusion 16), which keep one step of the full-frame ACT within the
  memory and time of a CPU step.
- **Configurations** (:data:`CONFIGS`) are small, named, and fixed before any evaluation (no
  tuning on the evaluation seeds): NDP is the plugin's default network (Table 1's NDP: two
  256-unit layers, 5 basis functions, the task's k); ACT and Diffusion are reduced.
  LeRobot's defaults (ACT ``dim_model`` 512 with 4 encoder, 1 decoder and 4 VAE-encoder
  layers and chunk 100; Diffusion ``down_dims`` 512/1024/2048 with 100 DDPM steps) are sized
  for GPUs, and 71 epochs of them on the three state sets and three seeds do not fit a 2-core
  CPU; the small ones keep each policy's structure (an action-chunking transformer with its
  VAE; a conditional 1-D U-Net denoiser with its observation window). Their image encoders
  are ResNet-18s trained from scratch (no pretrained weights can be downloaded here); ACT
  reads the full 240 x 320 frames (it has no resize option), Diffusion resizes them to
  96 x 128 and random-crops 90 % (its ``resize_shape`` / ``crop_ratio``).
- **Seeds** (``--seeds``, default 0 1 2): training seed ``S`` is ``lerobot-train --seed=S``;
  every run is scored on the same evaluation episodes. The runs go seed-major (every setup
  and policy at the first seed, then the next seed), so a partial grid already holds one
  seed of everything.
- **Table 1's rows** are read from the committed results file (``--table1``, its ``runs``:
  ``task``, ``model``, ``seed``, ``success_rate``): NN (``mlp``) and NDP (``ndp``) beside each
  state setup, mean +- std over its seeds (population std) and each seed's rate. The camera
  setup has none (Table 1's results file holds no camera run); a missing file is one line in
  the report.
- **Resumable.** Each step is skipped when its output exists: a dataset with
  ``meta/info.json``; a training run whose last checkpoint reached its steps; an evaluation
  with ``eval_info.json`` (written to ``eval.partial`` and renamed). An unfinished training
  run resumes from its last checkpoint (``lerobot-train --resume=true --config_path=...``;
  checkpoints every quarter of the steps). A run's commands are recorded in its ``run.json``
  and a rerun with other settings is refused in one line, so old numbers are never labelled
  with new settings. The report is rewritten after every run from what is on disk and says
  how many of the grid's runs are finished.
- Every step is a subprocess with ``--threads`` torch threads (1 by default), ``--jobs`` runs
  at a time (1 by default, so that each run's seconds per step are measured alone),
  its output in a log next to its outputs; a failed step is one line naming its log, and the
  other runs go on. Each run's training wall time (per process, resumes included) and steps
  give its seconds per step, the basis of any estimate of a longer or GPU run.

Layout of ``out``::

    <setup>/<policy>-seed<S>/train/       lerobot-train's output_dir (checkpoints/last/...)
    <setup>/<policy>-seed<S>/eval/        lerobot-eval's output_dir (eval_info.json, videos/)
    <setup>/<policy>-seed<S>/run.json     the run's commands, epochs and wall times
    <setup>/<policy>-seed<S>/{train,eval}.log
    collect-<setup>.log
    results.json  lerobot_policies.md  lerobot_policies.png

Usage::

    python tools/lerobot_policies.py [--out outputs/lerobot_policies]
        [--setups throw,pick,push] [--policies ndp,act,diffusion] [--seeds 0 1 2]
        [--epochs 71] [--steps act=400,pick:diffusion=300] [--batch-size N]
        [--table1 docs/results/table1.json] [--dry-run | --report-only]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ndp_il.core.errors import NdpError
from ndp_il.core.provenance import provenance
from ndp_il.evaluation.robots import DEFAULT_EVAL_SEED, wilson_interval
from ndp_il.studies.study_steps import save_png, write_text
from ndp_il.studies.table1 import StudySettings, collect_command

POLICIES = ("ndp", "act", "diffusion")
POLICY_LABELS = {"ndp": "NDP (plugin)", "act": "ACT", "diffusion": "Diffusion"}


@dataclass(frozen=True)
class Setup:
    """One setup of the comparison: its name, task and camera (None: from the state)."""

    name: str
    task: str
    camera: str | None

    @property
    def input(self) -> str:
        """``state`` or ``camera``."""
        return "state" if self.camera is None else "camera"


SETUPS = {"throw": Setup("throw", "throw", None), "pick": Setup("pick", "pick", None),
          "push": Setup("push", "push", None),
          "pick-camera": Setup("pick-camera", "pick", "side")}
"""Throw, Pick and Push from the state (Table 1's inputs), and Pick from its ``side`` camera."""
STATE_SETUPS = ("throw", "pick", "push")
"""The default ``--setups``: the state comparison."""
DEFAULT_EPOCHS = 71
"""Table 1's epochs (``ndp-il train --epochs 71``)."""
DEFAULT_SEEDS = (0, 1, 2)


@dataclass(frozen=True)
class PolicyConfig:
    """A named configuration: the ``--policy.*`` options given to ``lerobot-train``."""

    name: str
    options: dict[str, str]
    summary: str


_ACT_SMALL = {"dim_model": "128", "n_heads": "4", "dim_feedforward": "512",
              "n_encoder_layers": "2", "n_decoder_layers": "1", "n_vae_encoder_layers": "2",
              "latent_dim": "32", "chunk_size": "10", "n_action_steps": "5",
              "optimizer_lr": "1e-4", "optimizer_lr_backbone": "1e-4",
              "pretrained_backbone_weights": "null"}
_DIFFUSION_SMALL = {"down_dims": "[64,128,256]", "diffusion_step_embed_dim": "64",
                    "n_obs_steps": "2", "horizon": "16", "n_action_steps": "8",
                    "noise_scheduler_type": "DDIM", "num_train_timesteps": "100",
                    "num_inference_steps": "10", "optimizer_lr": "1e-4"}
CONFIGS: dict[tuple[str, str], PolicyConfig] = {
    ("ndp", "state"): PolicyConfig(
        "ndp-default", {},
        "the plugin's defaults = Table 1's NDP: MLP 2x256, the task's k, 5 basis functions, "
        "Adam 1e-3"),
    ("ndp", "camera"): PolicyConfig(
        "ndp-default", {},
        "the plugin's defaults with its image encoder (frames resized to 64x64)"),
    ("act", "state"): PolicyConfig(
        "act-small", dict(_ACT_SMALL),
        "dim_model 128, 4 heads, ffn 512, 2 encoder / 1 decoder / 2 VAE-encoder layers, "
        "chunk 10, 5 actions per chunk, Adam 1e-4"),
    ("act", "camera"): PolicyConfig(
        "act-small", dict(_ACT_SMALL),
        "act-small with a ResNet-18 from scratch on the full 240x320 frames"),
    ("diffusion", "state"): PolicyConfig(
        "diffusion-small", dict(_DIFFUSION_SMALL),
        "U-Net down_dims 64/128/256, 2 observations, horizon 16, 8 actions, DDIM 10 "
        "inference steps (100 training), Adam 1e-4"),
    ("diffusion", "camera"): PolicyConfig(
        "diffusion-small-96", {**_DIFFUSION_SMALL, "resize_shape": "[96,128]",
                               "crop_ratio": "0.9"},
        "diffusion-small with a ResNet-18 from scratch on frames resized to 96x128, "
        "random 90 % crops"),
}
"""The named configurations per (policy, input); see the module docstring."""

DEFAULT_BATCH: dict[tuple[str, str], int] = {
    ("ndp", "state"): 100, ("act", "state"): 32, ("diffusion", "state"): 32,
    ("ndp", "camera"): 32, ("act", "camera"): 8, ("diffusion", "camera"): 16,
}
"""Training batch per (policy, input); see the module docstring."""
TABLE1_MODELS = (("mlp", "NN (mlp)"), ("ndp", "NDP"))
"""Table 1's models shown beside each state setup, with their labels."""


@dataclass(frozen=True)
class Run:
    """One cell of the grid: a setup, a policy and a training seed."""

    setup: str
    policy: str
    seed: int

    @property
    def name(self) -> str:
        """``<setup>/<policy>-seed<S>``."""
        return f"{self.setup}/{self.policy}-seed{self.seed}"


@dataclass
class Settings:
    """The driver's options (``--help``)."""

    out: Path = Path("outputs/lerobot_policies")
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    episodes: int = 100
    eval_seed: int = DEFAULT_EVAL_SEED
    setups: tuple[str, ...] = STATE_SETUPS
    policies: tuple[str, ...] = POLICIES
    epochs: float = DEFAULT_EPOCHS
    steps_override: dict[tuple[str, str], int] = field(default_factory=dict)
    batch_override: dict[tuple[str, str], int] = field(default_factory=dict)
    demos: Path = Path("datasets/demos")
    camera_demos: Path = Path("datasets/demos_video")
    demo_episodes: int = 100
    demo_seed: int = 0
    eval_batch_size: int = 10
    threads: int = 1
    device: str = "cpu"
    num_workers: int = 0
    jobs: int = 1
    table1: Path = Path("docs/results/table1.json")
    dry_run: bool = False
    report_only: bool = False

    def runs(self) -> list[Run]:
        """Every run of the grid, seed-major (one seed of everything before the next)."""
        return [Run(setup, policy, seed) for seed in self.seeds for setup in self.setups
                for policy in self.policies]

    def dataset(self, setup: str) -> Path:
        """The folder of ``setup``'s demonstrations."""
        spec = SETUPS[setup]
        return (self.demos if spec.camera is None else self.camera_demos) / spec.task

    def total_frames(self, setup: str) -> int | None:
        """The frames of ``setup``'s dataset (its ``meta/info.json``; None: not there yet)."""
        try:
            info = json.loads((self.dataset(setup) / "meta" / "info.json").read_text())
            return int(info["total_frames"])
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def batch(self, setup: str, policy: str) -> int:
        """The training batch of ``policy`` on ``setup``."""
        default = DEFAULT_BATCH[(policy, SETUPS[setup].input)]
        return self.batch_override.get((setup, policy), default)

    def steps(self, setup: str, policy: str) -> int | None:
        """``--steps`` if given, else ``ceil(epochs x total_frames / batch)`` (None: no data)."""
        if (setup, policy) in self.steps_override:
            return self.steps_override[(setup, policy)]
        frames = self.total_frames(setup)
        if frames is None:
            return None
        return max(1, math.ceil(round(self.epochs * frames / self.batch(setup, policy), 9)))

    def folder(self, run: Run) -> Path:
        """``out/<setup>/<policy>-seed<S>``."""
        return Path(self.out) / run.setup / f"{run.policy}-seed{run.seed}"


# -- commands ------------------------------------------------------------------------------
def _bin(program: str) -> str:
    """A console script of this Python's environment (``lerobot-train``), else the name."""
    path = Path(sys.executable).parent / program
    return str(path) if path.exists() else program


def dataset_command(s: Settings, setup: str, resume: bool = False) -> list[str]:
    """``ndp-il`` arguments collecting ``setup``'s Table 1 set.

    ``--video`` for the camera set; ``resume`` continues an interrupted collection.
    """
    table1 = StudySettings(out=s.out, demos=s.dataset(setup).parent,
                           demo_episodes=s.demo_episodes, demo_seed=s.demo_seed)
    command = collect_command(table1, SETUPS[setup].task)
    if SETUPS[setup].camera is not None:
        command.append("--video")
    if resume:
        command.append("--resume")
    return command


def _input_features(s: Settings, setup: str) -> str | None:
    """``--policy.input_features`` for ACT / Diffusion from the camera (None: a state set).

    The frame and the robot's state, no ``observation.environment_state``.
    """
    camera = SETUPS[setup].camera
    if camera is None:
        return None
    info = s.dataset(setup) / "meta" / "info.json"
    try:
        features = json.loads(info.read_text())["features"]
        state = features["observation.state"]["shape"]
        frame = features[f"observation.images.{camera}"]["shape"]
    except (OSError, ValueError, KeyError, TypeError):
        return "<from the dataset's meta/info.json>"
    height, width, channels = frame
    return json.dumps({"observation.state": {"type": "STATE", "shape": list(state)},
                       f"observation.images.{camera}": {"type": "VISUAL",
                                                         "shape": [channels, height, width]}})


def policy_options(s: Settings, setup: str, policy: str) -> list[str]:
    """The ``--policy.*`` options of one run's named configuration."""
    steps = s.steps(setup, policy)
    config = CONFIGS[(policy, SETUPS[setup].input)]
    options = dict(config.options)
    if policy == "diffusion":  # LeRobot's 500 warm-up steps would be most of a small budget
        options["scheduler_warmup_steps"] = "<min(500, steps / 10)>" if steps is None else \
            str(min(500, max(1, steps // 10)))
    if policy != "ndp":
        features = _input_features(s, setup)
        if features is not None:
            options["input_features"] = features
    return [f"--policy.{key}={value}" for key, value in options.items()]


def train_command(s: Settings, run: Run) -> list[str]:
    """``lerobot-train`` of one run, from scratch.

    Before its dataset exists (a dry run) the steps are a placeholder naming the formula.
    """
    steps, batch = s.steps(run.setup, run.policy), s.batch(run.setup, run.policy)
    if steps is None:
        budget = [f"--steps=<ceil({s.epochs:g} x total_frames / {batch})>",
                  "--save_freq=<steps / 4>", "--log_freq=<steps / 20, at most 200>"]
    else:
        budget = [f"--steps={steps}", f"--save_freq={max(1, math.ceil(steps / 4))}",
                  f"--log_freq={max(1, min(200, steps // 20))}"]
    return [_bin("lerobot-train"), f"--policy.type={run.policy}",
            f"--dataset.repo_id=local/{SETUPS[run.setup].task}",
            f"--dataset.root={s.dataset(run.setup)}", "--dataset.video_backend=pyav",
            f"--policy.device={s.device}", "--policy.push_to_hub=false", budget[0],
            f"--batch_size={batch}", f"--num_workers={s.num_workers}", *budget[1:],
            f"--output_dir={s.folder(run) / 'train'}", "--wandb.enable=false",
            f"--seed={run.seed}", *policy_options(s, run.setup, run.policy)]


def resume_command(s: Settings, run: Run) -> list[str]:
    """``lerobot-train`` continuing one run from its last checkpoint."""
    config = _last(s, run) / "pretrained_model" / "train_config.json"
    return [_bin("lerobot-train"), f"--config_path={config}", "--resume=true"]


def eval_command(s: Settings, run: Run, out: Path | None = None) -> list[str]:
    """``lerobot-eval`` of one run's last checkpoint on the evaluation episodes."""
    setup = SETUPS[run.setup]
    return [_bin("lerobot-eval"), f"--policy.path={_last(s, run) / 'pretrained_model'}",
            f"--policy.device={s.device}", "--env.type=ndp_il", f"--env.task={setup.task}",
            *([f"--env.camera={setup.camera}"] if setup.camera else []),
            f"--eval.n_episodes={s.episodes}",
            f"--eval.batch_size={min(s.eval_batch_size, s.episodes)}", f"--seed={s.eval_seed}",
            f"--output_dir={out or s.folder(run) / 'eval'}"]


def shown(command: list[str]) -> str:
    """A command as a shell line, with its program's bare name (``lerobot-train ...``)."""
    program = command[0]
    if program == sys.executable:
        program, command = "ndp-il", command[3:]  # python -m ndp_il.cli
    else:
        program, command = Path(program).name, command[1:]
    return " ".join([program, *(shlex.quote(c) for c in command)])


# -- state on disk -------------------------------------------------------------------------
def _last(s: Settings, run: Run) -> Path:
    return s.folder(run) / "train" / "checkpoints" / "last"


def trained_steps(s: Settings, run: Run) -> int:
    """Steps of the run's last checkpoint (0: none)."""
    path = _last(s, run) / "training_state" / "training_step.json"
    try:
        return int(json.loads(path.read_text())["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def _eval_info(s: Settings, run: Run) -> Path:
    return s.folder(run) / "eval" / "eval_info.json"


def _record(s: Settings, run: Run) -> dict[str, Any]:
    try:
        return json.loads((s.folder(run) / "run.json").read_text())
    except (OSError, ValueError):
        return {}


def _save_record(s: Settings, run: Run, record: dict[str, Any]) -> None:
    folder = s.folder(run)
    folder.mkdir(parents=True, exist_ok=True)
    write_text(folder / "run.json", json.dumps(record, indent=2) + "\n")


def _differs(recorded: list[str], wanted: list[str]) -> str | None:
    """The first option of ``wanted`` that the recorded command does not have."""
    if recorded == wanted:
        return None
    missing = [option for option in wanted[1:] if option not in recorded[1:]]
    extra = [option for option in recorded[1:] if option not in wanted[1:]]
    return (missing or extra or ["the program"])[0]


def check_record(s: Settings, run: Run) -> None:
    """Refuse settings other than those the run's finished or started steps were run with."""
    record = _record(s, run)
    for step, wanted in (("train", train_command(s, run)), ("eval", eval_command(s, run))):
        recorded = record.get(f"{step}_command")
        if recorded is None:
            continue
        option = _differs(recorded, wanted)
        if option is not None:
            raise NdpError(f"{s.folder(run)} was {step}ed with other settings "
                           f"({option[:120]} differs; see its run.json): repeat them, or give "
                           f"another --out")


# -- running -------------------------------------------------------------------------------
def _environment(s: Settings) -> dict[str, str]:
    threads = str(s.threads)
    env = dict(os.environ, HF_HUB_OFFLINE="1", OMP_NUM_THREADS=threads,
               MKL_NUM_THREADS=threads)
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", env["MUJOCO_GL"])
    return env


_PROGRESS = re.compile(r"(step:\d+\S*|\d+/\d+ \[[^\]]*\]|\d+%\|)")


def _progress_line(log: Path, offset: int) -> str:
    """The newest progress line (a ``step:`` log line or a progress bar) after ``offset``."""
    try:
        with open(log, "rb") as handle:
            handle.seek(offset)
            text = handle.read().decode(errors="replace")
    except OSError:
        return ""
    for line in reversed(re.split(r"[\r\n]+", text)):
        if _PROGRESS.search(line):
            return line.strip()[-110:]
    return ""


def _last_line(log: Path) -> str:
    """The last line of a log that is not a progress bar or a warning (its error)."""
    from ndp_il.studies.study_steps import last_log_line

    return last_log_line(log, skip=lambda line: "warn" in line.lower())


def run_logged(command: list[str], log: Path, s: Settings, label: str,
               poll_s: float = 5.0, report_s: float = 30.0) -> float:
    """Run ``command`` with its output appended to ``log``, showing its progress; its seconds.

    Raises:
        NdpError: the command failed (one line: the exit status, the log's last line).
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as handle:
        handle.write(f"$ {shown(command)}\n")
        handle.flush()
        offset = handle.tell()
        began = time.perf_counter()
        process = subprocess.Popen(command, env=_environment(s), stdout=handle,
                                   stderr=subprocess.STDOUT)
        shown_at, last = began, ""
        try:
            while process.poll() is None:
                time.sleep(poll_s)
                now = time.perf_counter()
                if now - shown_at >= report_s:
                    line = _progress_line(log, offset)
                    if line and line != last:
                        print(f"  {label} [{now - began:.0f} s] {line}", flush=True)
                        last, shown_at = line, now
        except BaseException:  # Ctrl-C / SIGTERM: stop the child before leaving
            process.terminate()
            process.wait()
            raise
    seconds = time.perf_counter() - began
    if process.returncode != 0:
        last_line = _last_line(log)
        raise NdpError(f"{label} failed (exit {process.returncode}"
                       f"{': ' + last_line if last_line else ''}); see {log}")
    return seconds


def check_dataset(s: Settings, setup: str) -> None:
    """Refuse a dataset that is not the set the settings ask for (one line)."""
    path = s.dataset(setup)
    try:
        meta = json.loads((path / "meta" / "ndp_il.json").read_text())
        total = int(json.loads((path / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        raise NdpError(f"{path} is not a dataset collected by ndp-il collect") from None
    spec = SETUPS[setup]
    wanted = (spec.task, s.demo_episodes, s.demo_seed, True, spec.camera)
    found = (meta.get("task"), total, meta.get("seed"), bool(meta.get("only_success")),
             meta.get("camera"))
    if found != wanted:
        raise NdpError(f"{path} holds {found[1]} {found[0]} episodes from seed {found[2]} "
                       f"(only-success {found[3]}, camera {found[4]}), but {setup} asks for "
                       f"{s.demo_episodes} {spec.task} episodes from seed {s.demo_seed} "
                       f"(only-success True, camera {spec.camera}): give another --demos / "
                       f"--camera-demos")


def dataset_done(s: Settings, setup: str) -> bool:
    """Whether ``setup``'s dataset has been written (its ``meta/info.json`` and ndp-il's card)."""
    meta = s.dataset(setup) / "meta"
    try:
        total = int(json.loads((meta / "info.json").read_text()).get("total_episodes", 0))
    except (OSError, ValueError, TypeError, AttributeError):
        return False
    return (meta / "ndp_il.json").is_file() and total >= s.demo_episodes


def ensure_dataset(s: Settings, setup: str) -> None:
    """Collect ``setup``'s set when missing, then check it."""
    if not dataset_done(s, setup):
        command = dataset_command(s, setup, resume=s.dataset(setup).exists())
        print(f"collect {setup}: ndp-il {' '.join(map(shlex.quote, command))}", flush=True)
        seconds = run_logged([sys.executable, "-m", "ndp_il.cli", *command],
                             Path(s.out) / f"collect-{setup}.log", s, f"collect {setup}")
        print(f"collect {setup}: done in {seconds:.0f} s", flush=True)
    check_dataset(s, setup)


def train(s: Settings, run: Run) -> None:
    """Train one run (or finish it from its last checkpoint); skipped when finished."""
    steps = s.steps(run.setup, run.policy)
    if steps is None:  # ensure_dataset comes first
        raise NdpError(f"{s.dataset(run.setup)} has no meta/info.json: no steps for {run.name}")
    label = f"train {run.name}"
    done = trained_steps(s, run)
    if done >= steps:
        print(f"{label}: finished ({done} steps)", flush=True)
        return
    folder = s.folder(run)
    record = _record(s, run)
    command = train_command(s, run)
    if done > 0:
        runner = resume_command(s, run)
        print(f"{label}: resuming at step {done} of {steps}", flush=True)
    else:
        if (folder / "train").exists():  # started, no checkpoint yet: ours to redo
            shutil.rmtree(folder / "train")
        record["train_segments_s"], record["train_segment_steps"] = [], []
        runner = command
        print(f"{label}: {steps} steps: {shown(command)}", flush=True)
    record.update(train_command=command, epochs=s.epochs,
                  total_frames=s.total_frames(run.setup))
    record.setdefault("train_segments_s", [])
    record.setdefault("train_segment_steps", [])
    _save_record(s, run, record)
    seconds = run_logged(runner, folder / "train.log", s, label)
    record["train_segments_s"].append(round(seconds, 1))
    record["train_segment_steps"].append(trained_steps(s, run) - done)
    _save_record(s, run, record)
    if trained_steps(s, run) < steps:
        raise NdpError(f"{label} stopped at step {trained_steps(s, run)} of {steps}; "
                       f"see {folder / 'train.log'}")
    print(f"{label}: done in {seconds:.0f} s", flush=True)


def evaluate(s: Settings, run: Run) -> None:
    """Score one trained run with ``lerobot-eval``; skipped when its ``eval_info.json`` exists."""
    label = f"eval {run.name}"
    folder = s.folder(run)
    if _eval_info(s, run).is_file():
        print(f"{label}: finished", flush=True)
        return
    partial = folder / "eval.partial"
    if partial.exists():
        shutil.rmtree(partial)
    record = _record(s, run)
    record["eval_command"] = eval_command(s, run)
    _save_record(s, run, record)
    command = eval_command(s, run, out=partial)
    print(f"{label}: {s.episodes} episodes: {shown(command)}", flush=True)
    seconds = run_logged(command, folder / "eval.log", s, label)
    if not (partial / "eval_info.json").is_file():
        raise NdpError(f"{label} wrote no eval_info.json; see {folder / 'eval.log'}")
    record["eval_s"] = round(seconds, 1)
    _save_record(s, run, record)
    if (folder / "eval").exists():
        shutil.rmtree(folder / "eval")
    os.replace(partial, folder / "eval")
    print(f"{label}: done in {seconds:.0f} s", flush=True)


# -- results -------------------------------------------------------------------------------
def _successes(info: dict[str, Any]) -> list[bool]:
    """The per-episode successes of a lerobot-eval ``eval_info.json`` (its one task)."""
    if "per_task" in info:
        return [bool(x) for entry in info["per_task"] for x in entry["metrics"]["successes"]]
    suites = [v for k, v in info.items() if k not in ("overall", "per_group")]
    return [bool(x) for suite in suites for task in suite.values() for x in task["successes"]]


def _log_text(s: Settings, run: Run) -> str:
    try:
        return (s.folder(run) / "train.log").read_text(errors="replace")
    except OSError:
        return ""


def parameter_count(s: Settings, run: Run) -> int | None:
    """Learnable parameters (lerobot-train's log), else the tensors of ``model.safetensors``."""
    found = re.findall(r"num_learnable_params=(\d+)", _log_text(s, run))
    if found:
        return int(found[-1])
    path = _last(s, run) / "pretrained_model" / "model.safetensors"
    try:
        with open(path, "rb") as handle:
            header = json.loads(handle.read(int.from_bytes(handle.read(8), "little")))
    except (OSError, ValueError):
        return None
    return sum(math.prod(v["shape"]) for k, v in header.items() if k != "__metadata__")


_LOSS = re.compile(r"\bstep:\S+ .*?\bloss:([0-9.eE+-]+)")


def training_losses(s: Settings, run: Run) -> list[float]:
    """The training losses lerobot-train logged (every ``--log_freq`` steps), in order."""
    losses = []
    for match in _LOSS.finditer(_log_text(s, run)):
        try:
            losses.append(float(match.group(1)))
        except ValueError:
            continue
    return losses


def _mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and population std."""
    mean = sum(values) / len(values)
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))


def run_row(s: Settings, run: Run) -> dict[str, Any] | None:
    """One finished run's line of ``results.json`` (None: not evaluated)."""
    path = _eval_info(s, run)
    if not path.is_file():
        return None
    info = json.loads(path.read_text())
    successes = _successes(info)
    record = _record(s, run)
    spec = SETUPS[run.setup]
    batch = s.batch(run.setup, run.policy)
    steps = trained_steps(s, run) or s.steps(run.setup, run.policy)
    frames = record.get("total_frames") or s.total_frames(run.setup)
    config = CONFIGS[(run.policy, spec.input)]
    n, wins = len(successes), sum(successes)
    low, high = wilson_interval(wins, n) if n else (0.0, 0.0)
    segments = record.get("train_segments_s", [])
    segment_steps = record.get("train_segment_steps", [])
    trained_in_segments = sum(segment_steps) if len(segment_steps) == len(segments) else steps
    losses = training_losses(s, run)
    return {"setup": run.setup, "task": spec.task, "input": spec.input, "camera": spec.camera,
            "policy": run.policy, "seed": run.seed, "config_name": config.name,
            "config": config.summary, "policy_options": policy_options(s, run.setup, run.policy),
            "steps": steps, "batch_size": batch, "total_frames": frames,
            "epochs": round(steps * batch / frames, 2) if steps and frames else None,
            "parameters": parameter_count(s, run),
            "train_wall_s": round(sum(segments), 1) if segments else None,
            "train_segments_s": segments, "train_segment_steps": segment_steps,
            "s_per_step": round(sum(segments) / trained_in_segments, 4)
            if segments and trained_in_segments else None,
            "train_loss_first": losses[0] if losses else None,
            "train_loss_last": losses[-1] if losses else None,
            "eval_wall_s": record.get("eval_s"),
            "lerobot_eval_s": info.get("overall", {}).get("eval_s"),
            "episodes": n, "successes": wins, "success_rate": wins / n if n else None,
            "success_ci95": [low, high], "eval_seed": s.eval_seed, "train_seed": run.seed,
            "train_command": shown(record["train_command"]) if "train_command" in record
            else None,
            "eval_command": shown(record["eval_command"]) if "eval_command" in record else None}


def summarise(s: Settings, rows: list[dict]) -> list[dict[str, Any]]:
    """Per (setup, policy): the finished seeds' rates, mean +- std, parameters and s/step."""
    cells = []
    for setup in s.setups:
        for policy in s.policies:
            found = sorted((r for r in rows if r["setup"] == setup and r["policy"] == policy),
                           key=lambda r: r["seed"])
            rates = [r["success_rate"] for r in found]
            mean, std = _mean_std(rates) if rates else (None, None)
            timed = [r["s_per_step"] for r in found if r["s_per_step"] is not None]
            steps, frames = s.steps(setup, policy), s.total_frames(setup)
            planned = round(steps * s.batch(setup, policy) / frames, 2) if steps and frames \
                else None if (setup, policy) in s.steps_override else s.epochs
            cells.append({
                "setup": setup, "input": SETUPS[setup].input, "policy": policy,
                "config_name": CONFIGS[(policy, SETUPS[setup].input)].name,
                "steps": found[0]["steps"] if found else steps,
                "batch_size": s.batch(setup, policy),
                "epochs": found[0]["epochs"] if found else planned,
                "parameters": found[0]["parameters"] if found else None,
                "s_per_step": sum(timed) / len(timed) if timed else None,
                "seeds": [r["seed"] for r in found], "seed_rates": rates, "n": len(rates),
                "mean": mean, "std": std})
    return cells


def table1_rows(s: Settings) -> tuple[list[dict[str, Any]], str | None]:
    """Table 1's NN and NDP beside each state setup, from ``s.table1``; and a note or None.

    A missing or unreadable file gives no rows and a one-line note; the camera setup has none.
    """
    path = Path(s.table1)
    try:
        data = json.loads(path.read_text())
        runs = [r for r in data["runs"] if isinstance(r, dict)]
    except OSError:
        return [], f"Table 1: {path} not found; no Table 1 rows."
    except (ValueError, KeyError, TypeError):
        return [], f"Table 1: {path} holds no `runs` list; no Table 1 rows."
    settings = data.get("settings", {}) if isinstance(data.get("settings"), dict) else {}
    budget = f"ndp-il train, {settings.get('epochs', '?')} epochs, batch " \
             f"{settings.get('batch_size', '?')}"
    rows = []
    for setup in s.setups:
        spec = SETUPS[setup]
        if spec.camera is not None:
            continue
        for model, label in TABLE1_MODELS:
            found = sorted((r for r in runs if r.get("task") == spec.task
                            and r.get("model") == model and "success_rate" in r),
                           key=lambda r: r.get("seed", 0))
            if not found:
                continue
            rates = [float(r["success_rate"]) for r in found]
            mean, std = _mean_std(rates)
            rows.append({"setup": setup, "task": spec.task, "input": "state", "model": model,
                         "policy": label, "source": str(path), "budget": budget,
                         "epochs": settings.get("epochs"),
                         "batch_size": settings.get("batch_size"),
                         "seeds": [r.get("seed") for r in found], "seed_rates": rates,
                         "n": len(rates), "mean": mean, "std": std,
                         "episodes": found[0].get("episodes"),
                         "eval_seed": found[0].get("eval_seed")})
    return rows, None


def _minutes(seconds: float | None) -> str:
    return "—" if seconds is None else f"{seconds / 60:.1f} min"


def _rates(seeds: list, rates: list[float]) -> str:
    pairs = zip(seeds, rates, strict=True)
    return ", ".join(f"{rate:.2f} (seed {seed})" for seed, rate in pairs) or "—"


def _spread(mean: float | None, std: float | None, n: int) -> str:
    if mean is None:
        return "not run"
    return f"{mean:.2f} +- {std:.2f} (n={n})" if n > 1 else f"{mean:.2f} (n=1)"


def markdown(s: Settings, rows: list[dict], cells: list[dict], missing: list[dict],
             table1: list[dict], note: str | None) -> str:
    """The summary table (Table 1's rows first per setup), the per-run table, what is left."""
    total = len(rows) + len(missing)
    lines = ["| setup | input | policy | config | epochs | steps | batch | parameters | "
             "s/step | success, mean +- std over seeds | per seed |",
             "|---|---|---|---|---:|---:|---:|---:|---:|---|---|"]
    for setup in s.setups:
        for ref in (r for r in table1 if r["setup"] == setup):
            lines.append(f"| {setup} | state | Table 1 {ref['policy']} | ndp-il train | "
                         f"{ref['epochs'] if ref['epochs'] is not None else '—'} | — | "
                         f"{ref['batch_size'] if ref['batch_size'] is not None else '—'} | "
                         f"— | — | {_spread(ref['mean'], ref['std'], ref['n'])} | "
                         f"{_rates(ref['seeds'], ref['seed_rates'])} |")
        for cell in (c for c in cells if c["setup"] == setup):
            params = f"{cell['parameters']:,}" if cell["parameters"] else "—"
            per_step = f"{cell['s_per_step']:.3g}" if cell["s_per_step"] else "—"
            epochs = f"{cell['epochs']:g}" if cell["epochs"] is not None else "—"
            lines.append(f"| {setup} | {cell['input']} | {POLICY_LABELS[cell['policy']]} | "
                         f"{cell['config_name']} | {epochs} | {cell['steps'] or '—'} | "
                         f"{cell['batch_size']} | {params} | {per_step} | "
                         f"{_spread(cell['mean'], cell['std'], cell['n'])} | "
                         f"{_rates(cell['seeds'], cell['seed_rates'])} |")
    lines += ["", "| setup | policy | seed | steps | batch | train wall | s/step | eval wall | "
              "success (95 % CI) | training loss, first -> last |",
              "|---|---|---:|---:|---:|---:|---:|---:|---|---|"]
    for row in rows:
        low, high = row["success_ci95"]
        per_step = f"{row['s_per_step']:.3g}" if row["s_per_step"] else "—"
        loss = f"{row['train_loss_first']:.3g} -> {row['train_loss_last']:.3g}" \
            if row["train_loss_last"] is not None else "—"
        lines.append(f"| {row['setup']} | {POLICY_LABELS[row['policy']]} | {row['seed']} | "
                     f"{row['steps']} | {row['batch_size']} | {_minutes(row['train_wall_s'])} | "
                     f"{per_step} | {_minutes(row['eval_wall_s'])} | "
                     f"{row['success_rate']:.2f} [{low:.2f}, {high:.2f}] | {loss} |")
    lines.append("")
    if missing:
        lines.append(f"Partial: {len(rows)} of {total} runs finished.")
        failed = [f"{item['run']} ({item['reason']})" for item in missing
                  if item["reason"] != "not finished"]
        waiting = [item["run"] for item in missing if item["reason"] == "not finished"]
        if failed:
            lines.append(f"Failed: {', '.join(failed)}.")
        if waiting:
            lines.append(f"Not finished yet: {', '.join(waiting)}." if len(waiting) <= 12 else
                         f"Not finished yet: {len(waiting)} runs (results.json's `not_run`).")
    else:
        lines.append(f"All {total} runs finished.")
    lines.append("")
    lines.append(f"Success over {s.episodes} evaluation episodes (seeds {s.eval_seed}-"
                 f"{s.eval_seed + s.episodes - 1}), lerobot-eval; training seeds "
                 f"{', '.join(map(str, s.seeds))}; budget {s.epochs:g} epochs of each dataset's "
                 f"frames unless --steps says otherwise. Mean +- std over the finished seeds "
                 f"(population std); Wilson 95 % intervals per run; s/step is the training wall "
                 f"time (lerobot-train processes, start-up included) over its steps.")
    if note:
        lines.append(note)
    elif table1:
        ref = table1[0]
        lines.append(f"Table 1 rows: {ref['source']} ({ref['budget']}; {ref['episodes']} "
                     f"episodes from seed {ref['eval_seed']}).")
    lines.append("Configurations:")
    for (policy, kind), config in CONFIGS.items():
        if policy in s.policies and kind in {SETUPS[t].input for t in s.setups}:
            lines.append(f"- `{config.name}` ({POLICY_LABELS[policy]}, {kind}): "
                         f"{config.summary}")
    return "\n".join(lines) + "\n"


def plot(s: Settings, rows: list[dict], cells: list[dict], table1: list[dict],
         path: Path) -> None:
    """Bars per setup: Table 1's NN and NDP (hatched), then the policies.

    Each bar is the mean over seeds with its std, each seed a dot.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    groups = [*[(f"Table 1 {label}", None, model) for model, label in TABLE1_MODELS],
              *[(POLICY_LABELS[p], p, None) for p in s.policies]]
    colours = ["#c7c7c7", "#7f7f7f", "#1f77b4", "#ff7f0e", "#2ca02c"]
    fig = Figure(figsize=(2.0 + 2.4 * len(s.setups), 3.9))
    ax = fig.subplots()
    width = 0.8 / len(groups)
    for j, (_, policy, model) in enumerate(groups):
        for i, setup in enumerate(s.setups):
            x = i + (j - (len(groups) - 1) / 2) * width
            if policy is None:
                cell = next((r for r in table1 if r["setup"] == setup and r["model"] == model),
                            None)
                if cell is None:
                    continue
            else:
                cell = next(c for c in cells if c["setup"] == setup and c["policy"] == policy)
                if not cell["n"]:
                    ax.text(x, 0.02, "not run", rotation=90, ha="center", va="bottom",
                            fontsize=7)
                    continue
            mean, std = cell["mean"], cell["std"]
            ax.bar([x], [mean], width, yerr=[[std], [std]] if cell["n"] > 1 else None,
                   capsize=3, color=colours[j % len(colours)], edgecolor="k", linewidth=0.5,
                   hatch="//" if policy is None else None)
            ax.plot([x] * cell["n"], cell["seed_rates"], "k.", markersize=3)
            ax.text(x, min(1.0, mean + std) + 0.01, f"{mean:.2f}", ha="center", va="bottom",
                    fontsize=7)
    handles = [Patch(facecolor=colours[j % len(colours)], edgecolor="k", linewidth=0.5,
                     hatch="//" if policy is None else None, label=label)
               for j, (label, policy, _) in enumerate(groups)]
    ax.set_xticks(range(len(s.setups)),
                  [t if SETUPS[t].camera else f"{t} (state)" for t in s.setups])
    finished = f"; {len(rows)} of {len(s.runs())} runs" if len(rows) < len(s.runs()) else ""
    budget = "steps from --steps" if s.steps_override else f"{s.epochs:g} epochs"
    ax.set(ylabel="success rate", ylim=(0, 1.1), xlim=(-0.5, len(s.setups) - 0.5),
           title=f"lerobot-train ({budget}) + lerobot-eval ({s.episodes} episodes "
                 f"from seed {s.eval_seed})\nmean +- std over seeds, dots: seeds{finished}")
    ax.title.set_fontsize(8)
    ax.legend(handles=handles, fontsize=7, ncol=3, loc="upper center",
              bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    save_png(fig, path, dpi=100)


def write_report(s: Settings, failures: dict[Run, str]) -> dict[str, Any]:
    """``results.json``, ``lerobot_policies.md`` and ``.png`` from what is on disk."""
    rows, missing = [], []
    for run in s.runs():
        row = run_row(s, run)
        if row is not None:
            rows.append(row)
            continue
        missing.append({"run": run.name, "setup": run.setup, "policy": run.policy,
                        "seed": run.seed, "steps": s.steps(run.setup, run.policy),
                        "batch_size": s.batch(run.setup, run.policy),
                        "config_name": CONFIGS[(run.policy, SETUPS[run.setup].input)].name,
                        "reason": failures.get(run, "not finished")})
    cells = summarise(s, rows)
    table1, note = table1_rows(s)
    results = {"settings": {"seeds": list(s.seeds), "episodes": s.episodes,
                            "eval_seed": s.eval_seed, "setups": list(s.setups),
                            "policies": list(s.policies), "epochs": s.epochs,
                            "steps_override": {f"{k[0]}:{k[1]}": v
                                               for k, v in s.steps_override.items()},
                            "batch_sizes": {f"{t}:{p}": s.batch(t, p) for t in s.setups
                                            for p in s.policies},
                            "demos": str(s.demos), "camera_demos": str(s.camera_demos),
                            "demo_episodes": s.demo_episodes, "demo_seed": s.demo_seed,
                            "eval_batch_size": s.eval_batch_size, "threads": s.threads,
                            "device": s.device, "num_workers": s.num_workers,
                            "table1": str(s.table1)},
               "machine": {"cpus": os.cpu_count(), "threads": s.threads, "device": s.device},
               "configs": {f"{p}/{k}": {"name": c.name, "summary": c.summary,
                                        "options": c.options} for (p, k), c in CONFIGS.items()},
               "finished": len(rows), "total": len(rows) + len(missing),
               "summary": cells, "runs": rows, "not_run": missing,
               "table1": table1, "table1_note": note, "provenance": provenance()}
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text(out / "lerobot_policies.md", markdown(s, rows, cells, missing, table1, note))
    plot(s, rows, cells, table1, out / "lerobot_policies.png")
    return results


# -- the command line ----------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _names(text: str, choices: tuple[str, ...], option: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    wrong = [n for n in names if n not in choices]
    if wrong or not names:
        raise NdpError(f"{option}: unknown {', '.join(wrong) or 'empty list'}; choose from "
                       f"{','.join(choices)}")
    return tuple(dict.fromkeys(names))


def parse_budget(text: str | None, option: str) -> dict[tuple[str, str], int]:
    """``N`` (every run), or ``[SETUP:]POLICY=N`` entries separated by commas."""
    found: dict[tuple[str, str], int] = {}
    if not text:
        return found
    for entry in text.split(","):
        key, equals, value = entry.strip().rpartition("=")
        setup, _, policy = key.rpartition(":")
        try:
            number = int(value)
        except ValueError:
            number = 0
        setups = [setup] if setup else list(SETUPS)
        policies = [policy] if policy else list(POLICIES)
        if number < 1 or (equals and not policy) or (setup and setup not in SETUPS) or \
                (policy and policy not in POLICIES):
            raise NdpError(f"{option}: bad entry {entry.strip()!r}; give N or "
                           f"[SETUP:]POLICY=N with N >= 1, SETUP in {','.join(SETUPS)}, "
                           f"POLICY in {','.join(POLICIES)}")
        found.update({(t, p): number for t in setups for p in policies})
    return found


def build_parser() -> argparse.ArgumentParser:
    """The options of ``tools/lerobot_policies.py``."""
    p = _Parser(prog="lerobot_policies", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/lerobot_policies", help="results folder")
    p.add_argument("--setups", default=",".join(STATE_SETUPS),
                   help=f"comma-separated, of {','.join(SETUPS)} (default: the state "
                        f"comparison, {','.join(STATE_SETUPS)})")
    p.add_argument("--policies", default=",".join(POLICIES), help="ndp,act,diffusion")
    p.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS),
                   help="training seeds (default 0 1 2)")
    p.add_argument("--epochs", type=float, default=DEFAULT_EPOCHS,
                   help=f"passes over each dataset's frames (default {DEFAULT_EPOCHS}, "
                        f"Table 1's): steps = ceil(epochs x total_frames / batch)")
    p.add_argument("--steps", default=None,
                   help="training steps instead of --epochs: N, or [SETUP:]POLICY=N,...")
    p.add_argument("--batch-size", default=None,
                   help="training batch: N, or [SETUP:]POLICY=N,... (default: NDP 100, ACT "
                        "and Diffusion 32 from the state; 32 / 8 / 16 from the camera)")
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes (100)")
    p.add_argument("--eval-seed", type=int, default=DEFAULT_EVAL_SEED,
                   help=f"seed of evaluation episode 0 (default {DEFAULT_EVAL_SEED})")
    p.add_argument("--demos", default="datasets/demos", help="state sets (<demos>/<task>)")
    p.add_argument("--camera-demos", default="datasets/demos_video",
                   help="camera sets (<camera-demos>/<task>)")
    p.add_argument("--demo-episodes", type=int, default=100, help="demonstrations per set")
    p.add_argument("--demo-seed", type=int, default=0, help="seed of collection attempt 0")
    p.add_argument("--eval-batch-size", type=int, default=10,
                   help="lerobot-eval's parallel environments (does not change the seeds)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per step")
    p.add_argument("--device", default="cpu",
                   help="torch device of training and evaluation (--policy.device): cpu, "
                        "cuda, cuda:1, mps (default cpu)")
    p.add_argument("--jobs", type=int, default=1,
                   help="runs at a time (default 1: each run's s/step is then measured alone)")
    p.add_argument("--num-workers", type=int, default=0,
                   help="lerobot-train's data-loading processes (default 0: in the training "
                        "process; on a GPU machine a few hide LeRobot's per-sample loading)")
    p.add_argument("--table1", default="docs/results/table1.json",
                   help="Table 1's results file, whose NN and NDP rows are shown beside the "
                        "state setups (default docs/results/table1.json)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    mode.add_argument("--report-only", action="store_true",
                      help="write the report from the finished runs on disk, run nothing")
    return p


def settings_from(argv: list[str] | None) -> Settings:
    """Parse and check the options (one-line :class:`NdpError` for a bad value)."""
    args = build_parser().parse_args(argv)
    for name in ("episodes", "demo_episodes", "eval_batch_size", "threads", "jobs"):
        if getattr(args, name) < 1:
            raise NdpError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not (args.epochs > 0 and math.isfinite(args.epochs)):
        raise NdpError(f"--epochs must be > 0, got {args.epochs:g}")
    if any(seed < 0 for seed in args.seeds):
        raise NdpError(f"--seeds must be >= 0, got {' '.join(map(str, args.seeds))}")
    if args.demo_seed < 0 or args.eval_seed < 0:
        raise NdpError("--demo-seed and --eval-seed must be >= 0")
    if args.num_workers < 0:
        raise NdpError(f"--num-workers must be >= 0, got {args.num_workers}")
    if not re.fullmatch(r"cpu|mps|cuda(:\d+)?", args.device):
        raise NdpError(f"--device: unknown {args.device!r}; give cpu, cuda, cuda:N or mps")
    return Settings(out=Path(args.out), seeds=tuple(dict.fromkeys(args.seeds)),
                    episodes=args.episodes, eval_seed=args.eval_seed,
                    setups=_names(args.setups, tuple(SETUPS), "--setups"),
                    policies=_names(args.policies, POLICIES, "--policies"),
                    epochs=args.epochs, steps_override=parse_budget(args.steps, "--steps"),
                    batch_override=parse_budget(args.batch_size, "--batch-size"),
                    demos=Path(args.demos), camera_demos=Path(args.camera_demos),
                    demo_episodes=args.demo_episodes, demo_seed=args.demo_seed,
                    eval_batch_size=args.eval_batch_size, threads=args.threads,
                    device=args.device, num_workers=args.num_workers, jobs=args.jobs,
                    table1=Path(args.table1), dry_run=args.dry_run,
                    report_only=args.report_only)


def dry_run(s: Settings) -> None:
    """Print every step's command in the order they run; a finished step is marked."""
    for setup in s.setups:
        mark = "# finished: " if dataset_done(s, setup) else ""
        command = dataset_command(s, setup, resume=not mark and s.dataset(setup).exists())
        print(f"{mark}ndp-il {' '.join(map(shlex.quote, command))}")
    for run in s.runs():
        steps = s.steps(run.setup, run.policy)
        done = trained_steps(s, run)
        if steps is not None and 0 < done < steps:
            print(f"# resume at step {done}: {shown(resume_command(s, run))}")
        mark = "# finished: " if steps is not None and done >= steps else ""
        print(f"{mark}{shown(train_command(s, run))}")
        mark = "# finished: " if _eval_info(s, run).is_file() else ""
        print(f"{mark}{shown(eval_command(s, run))}")


def run(s: Settings) -> dict[Run, str]:
    """Every run of the grid, ``s.jobs`` at a time in the grid's order; the failed ones.

    Returns the failed runs and their one-line errors; the report is rewritten after every
    run.
    """
    failures: dict[Run, str] = {}
    runs = s.runs()
    began = time.perf_counter()
    for setup in s.setups:
        try:
            ensure_dataset(s, setup)
        except NdpError as err:
            print(f"failed: {err}", file=sys.stderr, flush=True)
            failures.update({r: "no dataset" for r in runs if r.setup == setup})
    lock = threading.Lock()

    def one(index: int, item: Run) -> None:
        print(f"[{index}/{len(runs)}] {item.name} "
              f"({(time.perf_counter() - began) / 60:.1f} min so far)", flush=True)
        try:
            check_record(s, item)
            train(s, item)
            evaluate(s, item)
        except NdpError as err:
            print(f"failed: {err}", file=sys.stderr, flush=True)
            with lock:
                failures[item] = "failed: see its logs"
        with lock:
            write_report(s, failures)

    todo = [(index, item) for index, item in enumerate(runs, 1) if item not in failures]
    with ThreadPoolExecutor(max(1, s.jobs)) as pool:  # each step is a subprocess
        for done in [pool.submit(one, index, item) for index, item in todo]:
            done.result()
    return failures


def main(argv: list[str] | None = None) -> int:
    """The command line: collect, train, evaluate, report (``--help``)."""
    try:
        s = settings_from(argv)
    except SystemExit as parsed:  # --help (0) or argparse's one-line error (2)
        return parsed.code if isinstance(parsed.code, int) else 2
    except NdpError as err:
        print(f"lerobot_policies: error: {err}", file=sys.stderr)
        return 2
    try:
        if s.dry_run:
            dry_run(s)
            return 0
        failures = {} if s.report_only else run(s)
        results = write_report(s, failures)
    except NdpError as err:
        print(f"lerobot_policies: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lerobot_policies: interrupted; run the same command again to continue",
              file=sys.stderr)
        return 130
    out = Path(s.out)
    print(f"wrote {out / 'results.json'}, {out / 'lerobot_policies.md'}, "
          f"{out / 'lerobot_policies.png'} ({results['finished']} of {results['total']} runs "
          f"finished)", flush=True)
    if failures:
        print(f"lerobot_policies: {len(failures)} of {len(s.runs())} runs failed (their logs "
              f"say why)", file=sys.stderr)
        return 1
    return 0
