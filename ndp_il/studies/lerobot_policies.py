"""NDP beside LeRobot's own policies: NDP (the plugin), ACT and Diffusion Policy, one trainer.

What it measures: on Table 1's two sets of 100 demonstrations, Throw from the state and Pick
from the camera, each policy is trained by LeRobot's own ``lerobot-train`` on the same
dataset (NDP through the ``--policy.type=ndp`` plugin) and scored by ``lerobot-eval
--env.type=ndp_il`` on the same evaluation episodes (episode ``j`` resets with seed
``eval_seed + j``, 1,000,000 + j by default, as Table 1's), with the task's success rule; the
report puts the success rates (Wilson 95 % intervals) beside Table 1's NN and NDP, with each
run's budget: steps, batch, parameters, training and evaluation wall time.

Decisions:

- **Data.** The datasets are Table 1's, collected by :func:`ndp_il.studies.table1.collect_command`
  when missing (``ndp-il collect --task TASK --episodes 100 --seed 0 --only-success``, with
  ``--video`` for the camera set: Pick's ``side`` camera, 320 x 240 frames). A dataset found
  on disk must hold the same episodes (count, first seed, only-success, camera), else the run
  is refused in one line.
- **Inputs.** Throw: ``observation.state`` (the robot's 29 entries) and
  ``observation.environment_state`` (cube and bin) for every policy. Pick from the camera:
  the frame and the robot's own state, not the cube's position: ACT and Diffusion get
  ``--policy.input_features`` without ``observation.environment_state``; NDP's image model
  reads only the robot's entries of ``s`` by construction (as Table 1's camera NDP), and
  resizes the frame to 64 x 64.
- **Configurations** (:data:`CONFIGS`) are small, named, and fixed before any evaluation (no
  tuning on the evaluation seeds): NDP is the plugin's default network (Table 1's NDP: two
  256-unit layers, 5 basis functions, replanning every 5 steps); ACT and Diffusion are
  reduced to fit a 2-core CPU (LeRobot's defaults are sized for GPUs). Their image encoders
  are ResNet-18s trained from scratch (no pretrained weights can be downloaded here); ACT
  reads the full 240 x 320 frames (it has no resize option), Diffusion resizes them to
  96 x 128 and random-crops 90 % (its ``resize_shape`` / ``crop_ratio``).
- **Budgets** (:data:`DEFAULT_BUDGETS`, overridable per task and policy) were sized from
  steps/s measured on this machine so that the whole grid, training and 100-episode
  evaluation of 6 runs, takes about 90 minutes on one core; the budgets are far below the
  policies' published ones and are reported with every number.
- **Resumable.** Each step is skipped when its output exists: a dataset with
  ``meta/info.json``; a training run whose last checkpoint reached its steps; an evaluation
  with ``eval_info.json`` (written to ``eval.partial`` and renamed). An unfinished training
  run resumes from its last checkpoint (``lerobot-train --resume=true --config_path=...``;
  checkpoints every quarter of the steps). A run's commands are recorded with it and a rerun
  with other settings is refused, so old numbers are never labelled with new settings.
- Every step is a subprocess with ``--threads`` torch threads (1 by default), one at a time,
  its output in a log next to its outputs; a failed step is one line naming its log, and the
  other runs go on.

Layout of ``out``::

    <task>/<policy>/train/          lerobot-train's output_dir (checkpoints/last/pretrained_model)
    <task>/<policy>/eval/           lerobot-eval's output_dir (eval_info.json, videos/)
    <task>/<policy>/run.json        the run's commands and wall times
    <task>/<policy>/{train,eval}.log
    collect-<task>.log
    results.json  lerobot_policies.md  lerobot_policies.png

Usage::

    python tools/lerobot_policies.py [--out outputs/lerobot_policies] [--tasks throw,pick]
        [--policies ndp,act,diffusion] [--steps act=400,pick:diffusion=300] [--dry-run]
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
import time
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
    """One task of the comparison: its name and camera (None: from the state)."""

    task: str
    camera: str | None

    @property
    def input(self) -> str:
        """``state`` or ``camera``."""
        return "state" if self.camera is None else "camera"


SETUPS = {"throw": Setup("throw", None), "pick": Setup("pick", "side")}
"""Table 1's two sets: Throw from the state, Pick from its ``side`` camera."""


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
        "the plugin's defaults = Table 1's NDP: MLP 2x256, the task's k (5 on Throw and "
        "Pick), 5 basis functions, Adam 1e-3"),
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

DEFAULT_BUDGETS: dict[tuple[str, str], tuple[int, int]] = {
    ("throw", "ndp"): (1000, 100),
    ("throw", "act"): (1500, 32),
    ("throw", "diffusion"): (1000, 32),
    ("pick", "ndp"): (1000, 32),
    ("pick", "act"): (250, 8),
    ("pick", "diffusion"): (300, 16),
}
"""(steps, batch size) per (task, policy), sized on this 2-core machine (one thread) so that
the whole grid takes about 90 minutes (docs/lerobot.md)."""

TABLE1: dict[str, list[dict[str, Any]]] = {
    "throw": [
        {"policy": "NN (mlp)", "seed_rates": [0.27, 0.41, 0.10]},
        {"policy": "NDP", "seed_rates": [0.39, 0.48, 0.32]},
    ],
    "pick": [
        {"policy": "CNN (image)", "seed_rates": [0.85]},
        {"policy": "NDP (image)", "seed_rates": [0.92]},
    ],
}
"""Table 1's measured rows beside which the runs are shown (docs/table1.md: ``ndp-il report``,
``ndp-il train`` 71 epochs, batch 100, Adam 1e-3, the same 100 evaluation episodes; success
per training seed 0, 1, 2; Pick from the camera was run with seed 0 only)."""
TABLE1_BUDGET = "ndp-il train, 71 epochs, batch 100"


@dataclass
class Settings:
    """The driver's options (``--help``)."""

    out: Path = Path("outputs/lerobot_policies")
    seed: int = 0
    episodes: int = 100
    eval_seed: int = DEFAULT_EVAL_SEED
    tasks: tuple[str, ...] = tuple(SETUPS)
    policies: tuple[str, ...] = POLICIES
    steps: dict[tuple[str, str], int] = field(default_factory=dict)
    batch_size: dict[tuple[str, str], int] = field(default_factory=dict)
    demos: Path = Path("datasets/demos")
    camera_demos: Path = Path("datasets/demos_video")
    demo_episodes: int = 100
    demo_seed: int = 0
    eval_batch_size: int = 10
    threads: int = 1
    dry_run: bool = False

    def budget(self, task: str, policy: str) -> tuple[int, int]:
        """(steps, batch size) of one run."""
        steps, batch = DEFAULT_BUDGETS[(task, policy)]
        return self.steps.get((task, policy), steps), self.batch_size.get((task, policy), batch)

    def dataset(self, task: str) -> Path:
        """The folder of ``task``'s demonstrations."""
        return (self.demos if SETUPS[task].camera is None else self.camera_demos) / task


# -- commands ------------------------------------------------------------------------------
def _bin(program: str) -> str:
    """A console script of this Python's environment (``lerobot-train``), else the name."""
    path = Path(sys.executable).parent / program
    return str(path) if path.exists() else program


def dataset_command(s: Settings, task: str, resume: bool = False) -> list[str]:
    """``ndp-il`` arguments collecting ``task``'s Table 1 set.

    ``--video`` for the camera set; ``resume`` continues an interrupted collection.
    """
    table1 = StudySettings(out=s.out, demos=s.dataset(task).parent,
                           demo_episodes=s.demo_episodes, demo_seed=s.demo_seed)
    command = collect_command(table1, task)
    if SETUPS[task].camera is not None:
        command.append("--video")
    if resume:
        command.append("--resume")
    return command


def _input_features(s: Settings, task: str) -> str | None:
    """``--policy.input_features`` for ACT / Diffusion from the camera (None: a state set).

    The frame and the robot's state, no ``observation.environment_state``.
    """
    camera = SETUPS[task].camera
    if camera is None:
        return None
    info = s.dataset(task) / "meta" / "info.json"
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


def policy_options(s: Settings, task: str, policy: str) -> list[str]:
    """The ``--policy.*`` options of one run's named configuration."""
    steps, _ = s.budget(task, policy)
    config = CONFIGS[(policy, SETUPS[task].input)]
    options = dict(config.options)
    if policy == "diffusion":  # LeRobot's 500 warm-up steps would be most of a small budget
        options["scheduler_warmup_steps"] = str(min(500, max(1, steps // 10)))
    if policy != "ndp":
        features = _input_features(s, task)
        if features is not None:
            options["input_features"] = features
    return [f"--policy.{key}={value}" for key, value in options.items()]


def run_folder(s: Settings, task: str, policy: str) -> Path:
    """``out/<task>/<policy>``."""
    return Path(s.out) / task / policy


def train_command(s: Settings, task: str, policy: str) -> list[str]:
    """``lerobot-train`` of one run, from scratch."""
    steps, batch = s.budget(task, policy)
    return [_bin("lerobot-train"), f"--policy.type={policy}",
            f"--dataset.repo_id=local/{task}", f"--dataset.root={s.dataset(task)}",
            "--dataset.video_backend=pyav", "--policy.device=cpu", "--policy.push_to_hub=false",
            f"--steps={steps}", f"--batch_size={batch}", "--num_workers=0",
            f"--save_freq={max(1, math.ceil(steps / 4))}",
            f"--log_freq={max(1, min(200, steps // 20))}",
            f"--output_dir={run_folder(s, task, policy) / 'train'}", "--wandb.enable=false",
            f"--seed={s.seed}", *policy_options(s, task, policy)]


def resume_command(s: Settings, task: str, policy: str) -> list[str]:
    """``lerobot-train`` continuing one run from its last checkpoint."""
    config = _last(s, task, policy) / "pretrained_model" / "train_config.json"
    return [_bin("lerobot-train"), f"--config_path={config}", "--resume=true"]


def eval_command(s: Settings, task: str, policy: str, out: Path | None = None) -> list[str]:
    """``lerobot-eval`` of one run's last checkpoint on the evaluation episodes."""
    folder = run_folder(s, task, policy)
    camera = SETUPS[task].camera
    return [_bin("lerobot-eval"),
            f"--policy.path={_last(s, task, policy) / 'pretrained_model'}",
            "--policy.device=cpu", "--env.type=ndp_il", f"--env.task={task}",
            *([f"--env.camera={camera}"] if camera else []),
            f"--eval.n_episodes={s.episodes}",
            f"--eval.batch_size={min(s.eval_batch_size, s.episodes)}", f"--seed={s.eval_seed}",
            f"--output_dir={out or folder / 'eval'}"]


def shown(command: list[str]) -> str:
    """A command as a shell line, with its program's bare name (``lerobot-train ...``)."""
    program = command[0]
    if program == sys.executable:
        program, command = "ndp-il", command[3:]  # python -m ndp_il.cli
    else:
        program, command = Path(program).name, command[1:]
    return " ".join([program, *(shlex.quote(c) for c in command)])


# -- state on disk -------------------------------------------------------------------------
def _last(s: Settings, task: str, policy: str) -> Path:
    return run_folder(s, task, policy) / "train" / "checkpoints" / "last"


def trained_steps(s: Settings, task: str, policy: str) -> int:
    """Steps of the run's last checkpoint (0: none)."""
    path = _last(s, task, policy) / "training_state" / "training_step.json"
    try:
        return int(json.loads(path.read_text())["step"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def _eval_info(s: Settings, task: str, policy: str) -> Path:
    return run_folder(s, task, policy) / "eval" / "eval_info.json"


def _record(s: Settings, task: str, policy: str) -> dict[str, Any]:
    path = run_folder(s, task, policy) / "run.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _save_record(s: Settings, task: str, policy: str, record: dict[str, Any]) -> None:
    folder = run_folder(s, task, policy)
    folder.mkdir(parents=True, exist_ok=True)
    write_text(folder / "run.json", json.dumps(record, indent=2) + "\n")


def _differs(recorded: list[str], wanted: list[str]) -> str | None:
    """The first option of ``wanted`` that the recorded command does not have."""
    if recorded == wanted:
        return None
    missing = [option for option in wanted[1:] if option not in recorded[1:]]
    extra = [option for option in recorded[1:] if option not in wanted[1:]]
    return (missing or extra or ["the program"])[0]


def check_record(s: Settings, task: str, policy: str) -> None:
    """Refuse settings other than those the run's finished or started steps were run with."""
    record = _record(s, task, policy)
    for step, wanted in (("train", train_command(s, task, policy)),
                         ("eval", eval_command(s, task, policy))):
        recorded = record.get(f"{step}_command")
        if recorded is None:
            continue
        option = _differs(recorded, wanted)
        if option is not None:
            raise NdpError(f"{run_folder(s, task, policy)} was {step}ed with other settings "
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


def check_dataset(s: Settings, task: str) -> None:
    """Refuse a dataset that is not the set the settings ask for (one line)."""
    path = s.dataset(task)
    try:
        meta = json.loads((path / "meta" / "ndp_il.json").read_text())
        total = int(json.loads((path / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        raise NdpError(f"{path} is not a dataset collected by ndp-il collect") from None
    camera = SETUPS[task].camera
    wanted = (task, s.demo_episodes, s.demo_seed, True, camera)
    found = (meta.get("task"), total, meta.get("seed"), bool(meta.get("only_success")),
             meta.get("camera"))
    if found != wanted:
        raise NdpError(f"{path} holds {found[1]} {found[0]} episodes from seed {found[2]} "
                       f"(only-success {found[3]}, camera {found[4]}), but the comparison "
                       f"asks for {s.demo_episodes} from seed {s.demo_seed} (only-success "
                       f"True, camera {camera}): give another --demos / --camera-demos")


def dataset_done(s: Settings, task: str) -> bool:
    """Whether ``task``'s dataset has been written (its ``meta/info.json`` and ndp-il's card)."""
    meta = s.dataset(task) / "meta"
    return (meta / "info.json").is_file() and (meta / "ndp_il.json").is_file() and \
        json.loads((meta / "info.json").read_text()).get("total_episodes", 0) >= \
        s.demo_episodes


def ensure_dataset(s: Settings, task: str) -> None:
    """Collect ``task``'s set when missing, then check it."""
    if not dataset_done(s, task):
        command = dataset_command(s, task, resume=s.dataset(task).exists())
        print(f"collect {task}: ndp-il {' '.join(map(shlex.quote, command))}", flush=True)
        seconds = run_logged([sys.executable, "-m", "ndp_il.cli", *command],
                             Path(s.out) / f"collect-{task}.log", s, f"collect {task}")
        print(f"collect {task}: done in {seconds:.0f} s", flush=True)
    check_dataset(s, task)


def train(s: Settings, task: str, policy: str) -> None:
    """Train one run (or finish it from its last checkpoint); skipped when finished."""
    steps, _ = s.budget(task, policy)
    label = f"train {task}/{policy}"
    done = trained_steps(s, task, policy)
    if done >= steps:
        print(f"{label}: finished ({done} steps)", flush=True)
        return
    folder = run_folder(s, task, policy)
    record = _record(s, task, policy)
    command = train_command(s, task, policy)
    if done > 0:
        runner = resume_command(s, task, policy)
        print(f"{label}: resuming at step {done} of {steps}", flush=True)
    else:
        if (folder / "train").exists():  # started, no checkpoint yet: ours to redo
            shutil.rmtree(folder / "train")
        runner = command
        print(f"{label}: {steps} steps: {shown(command)}", flush=True)
    record["train_command"] = command
    record.setdefault("train_segments_s", [])
    _save_record(s, task, policy, record)
    seconds = run_logged(runner, folder / "train.log", s, label)
    record["train_segments_s"].append(round(seconds, 1))
    _save_record(s, task, policy, record)
    if trained_steps(s, task, policy) < steps:
        raise NdpError(f"{label} stopped at step {trained_steps(s, task, policy)} of {steps}; "
                       f"see {folder / 'train.log'}")
    print(f"{label}: done in {seconds:.0f} s", flush=True)


def evaluate(s: Settings, task: str, policy: str) -> None:
    """Score one trained run with ``lerobot-eval``; skipped when its ``eval_info.json`` exists."""
    label = f"eval {task}/{policy}"
    folder = run_folder(s, task, policy)
    if _eval_info(s, task, policy).is_file():
        print(f"{label}: finished", flush=True)
        return
    partial = folder / "eval.partial"
    if partial.exists():
        shutil.rmtree(partial)
    record = _record(s, task, policy)
    record["eval_command"] = eval_command(s, task, policy)
    _save_record(s, task, policy, record)
    command = eval_command(s, task, policy, out=partial)
    print(f"{label}: {s.episodes} episodes: {shown(command)}", flush=True)
    seconds = run_logged(command, folder / "eval.log", s, label)
    if not (partial / "eval_info.json").is_file():
        raise NdpError(f"{label} wrote no eval_info.json; see {folder / 'eval.log'}")
    record["eval_s"] = round(seconds, 1)
    _save_record(s, task, policy, record)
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


def parameter_count(s: Settings, task: str, policy: str) -> int | None:
    """Learnable parameters (lerobot-train's log), else the tensors of ``model.safetensors``."""
    log = run_folder(s, task, policy) / "train.log"
    try:
        found = re.findall(r"num_learnable_params=(\d+)", log.read_text(errors="replace"))
    except OSError:
        found = []
    if found:
        return int(found[-1])
    path = _last(s, task, policy) / "pretrained_model" / "model.safetensors"
    try:
        with open(path, "rb") as handle:
            header = json.loads(handle.read(int.from_bytes(handle.read(8), "little")))
    except (OSError, ValueError):
        return None
    return sum(math.prod(v["shape"]) for k, v in header.items() if k != "__metadata__")


def run_row(s: Settings, task: str, policy: str) -> dict[str, Any] | None:
    """One finished run's line of ``results.json`` (None: not evaluated)."""
    path = _eval_info(s, task, policy)
    if not path.is_file():
        return None
    info = json.loads(path.read_text())
    successes = _successes(info)
    record = _record(s, task, policy)
    steps, batch = s.budget(task, policy)
    config = CONFIGS[(policy, SETUPS[task].input)]
    n, wins = len(successes), sum(successes)
    low, high = wilson_interval(wins, n) if n else (0.0, 0.0)
    segments = record.get("train_segments_s", [])
    return {"task": task, "input": SETUPS[task].input, "camera": SETUPS[task].camera,
            "policy": policy, "config_name": config.name, "config": config.summary,
            "policy_options": policy_options(s, task, policy),
            "steps": trained_steps(s, task, policy) or steps, "batch_size": batch,
            "parameters": parameter_count(s, task, policy),
            "train_wall_s": round(sum(segments), 1) if segments else None,
            "train_segments_s": segments, "eval_wall_s": record.get("eval_s"),
            "lerobot_eval_s": info.get("overall", {}).get("eval_s"),
            "episodes": n, "successes": wins, "success_rate": wins / n if n else None,
            "success_ci95": [low, high], "eval_seed": s.eval_seed, "train_seed": s.seed,
            "train_command": shown(record["train_command"]) if "train_command" in record
            else None,
            "eval_command": shown(record["eval_command"]) if "eval_command" in record else None}


def table1_rows(task: str) -> list[dict[str, Any]]:
    """Table 1's rows for ``task``: seed 0's success with its Wilson interval, mean and std."""
    rows = []
    for entry in TABLE1[task]:
        rates = entry["seed_rates"]
        mean = sum(rates) / len(rates)
        std = math.sqrt(sum((r - mean) ** 2 for r in rates) / len(rates))
        wins = round(rates[0] * 100)
        rows.append({"task": task, "input": SETUPS[task].input, "policy": entry["policy"],
                     "source": "Table 1 (docs/table1.md)", "budget": TABLE1_BUDGET,
                     "seed0_success_rate": rates[0], "seed0_ci95": list(wilson_interval(wins, 100)),
                     "seed_rates": rates, "mean": mean, "std": std, "episodes": 100})
    return rows


def _minutes(seconds: float | None) -> str:
    return "—" if seconds is None else f"{seconds / 60:.1f} min"


def markdown(s: Settings, rows: list[dict], missing: list[dict]) -> str:
    """The comparison table (Table 1's rows first per task), with the runs not done."""
    lines = ["| task | input | policy | config | steps | batch | parameters | train wall | "
             "eval wall | success (95 % CI) |", "|---|---|---|---|---:|---:|---:|---:|---:|---|"]
    for task in s.tasks:
        for ref in table1_rows(task):
            seeds = len(ref["seed_rates"])
            spread = f"; {ref['mean']:.2f} +- {ref['std']:.2f} over {seeds} seeds" \
                if seeds > 1 else ""
            low, high = ref["seed0_ci95"]
            lines.append(f"| {task} | {ref['input']} | Table 1 {ref['policy']} | ndp-il train | "
                         f"71 epochs | 100 | — | — | — | {ref['seed0_success_rate']:.2f} "
                         f"[{low:.2f}, {high:.2f}] (seed 0{spread}) |")
        for row in rows:
            if row["task"] != task:
                continue
            low, high = row["success_ci95"]
            params = f"{row['parameters']:,}" if row["parameters"] else "—"
            lines.append(f"| {task} | {row['input']} | {POLICY_LABELS[row['policy']]} | "
                         f"{row['config_name']} | {row['steps']} | {row['batch_size']} | "
                         f"{params} | {_minutes(row['train_wall_s'])} | "
                         f"{_minutes(row['eval_wall_s'])} | {row['success_rate']:.2f} "
                         f"[{low:.2f}, {high:.2f}] |")
        for item in missing:
            if item["task"] == task:
                lines.append(f"| {task} | {SETUPS[task].input} | "
                             f"{POLICY_LABELS[item['policy']]} | {item['config_name']} | "
                             f"{item['steps']} | {item['batch_size']} | — | — | — | not run "
                             f"({item['reason']}) |")
    lines.append("")
    lines.append(f"Success over {s.episodes} evaluation episodes (seeds {s.eval_seed}-"
                 f"{s.eval_seed + s.episodes - 1}), training seed {s.seed}, lerobot-eval; "
                 f"Wilson 95 % intervals. Configurations:")
    for (policy, kind), config in CONFIGS.items():
        if policy in s.policies and kind in {SETUPS[t].input for t in s.tasks}:
            lines.append(f"- `{config.name}` ({POLICY_LABELS[policy]}, {kind}): "
                         f"{config.summary}")
    return "\n".join(lines) + "\n"


def plot(s: Settings, rows: list[dict], path: Path) -> None:
    """Bars per task: Table 1's NN and NDP (hatched), then the runs; Wilson intervals."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    groups = [("Table 1 NN (pick: image CNN)", None), ("Table 1 NDP", None),
              *[(POLICY_LABELS[p], p) for p in s.policies]]
    colours = ["#c7c7c7", "#7f7f7f", "#1f77b4", "#ff7f0e", "#2ca02c"]
    fig = Figure(figsize=(2.0 + 2.4 * len(s.tasks), 3.9))
    ax = fig.subplots()
    width = 0.8 / len(groups)
    for j, (_, policy) in enumerate(groups):
        for i, task in enumerate(s.tasks):
            x = i + (j - (len(groups) - 1) / 2) * width
            if policy is None:
                ref = table1_rows(task)[j]
                rate, (low, high) = ref["seed0_success_rate"], ref["seed0_ci95"]
            else:
                row = next((r for r in rows if r["task"] == task and r["policy"] == policy),
                           None)
                if row is None:
                    ax.text(x, 0.02, "not run", rotation=90, ha="center", va="bottom",
                            fontsize=7)
                    continue
                rate, (low, high) = row["success_rate"], row["success_ci95"]
            ax.bar([x], [rate], width, yerr=[[max(0.0, rate - low)], [max(0.0, high - rate)]],
                   capsize=3, color=colours[j % len(colours)], edgecolor="k", linewidth=0.5,
                   hatch="//" if policy is None else None)
            ax.text(x, high + 0.01, f"{rate:.2f}", ha="center", va="bottom", fontsize=7)
    handles = [Patch(facecolor=colours[j % len(colours)], edgecolor="k", linewidth=0.5,
                     hatch="//" if policy is None else None, label=label)
               for j, (label, policy) in enumerate(groups)]
    ax.set_xticks(range(len(s.tasks)), [f"{t} ({SETUPS[t].input})" for t in s.tasks])
    ax.set(ylabel="success rate", ylim=(0, 1.08),
           title=f"lerobot-train + lerobot-eval: {s.episodes} episodes from seed "
                 f"{s.eval_seed} (Wilson 95 %)")
    ax.title.set_fontsize(9)
    ax.legend(handles=handles, fontsize=7, ncol=3, loc="upper center",
              bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    save_png(fig, path, dpi=100)


def write_report(s: Settings, failures: dict[tuple[str, str], str]) -> dict[str, Any]:
    """``results.json``, ``lerobot_policies.md`` and ``.png`` from what is finished."""
    rows, missing = [], []
    for task in s.tasks:
        for policy in s.policies:
            row = run_row(s, task, policy)
            if row is not None:
                rows.append(row)
                continue
            steps, batch = s.budget(task, policy)
            missing.append({"task": task, "policy": policy, "steps": steps, "batch_size": batch,
                            "config_name": CONFIGS[(policy, SETUPS[task].input)].name,
                            "reason": failures.get((task, policy), "not finished")})
    results = {"settings": {"seed": s.seed, "episodes": s.episodes, "eval_seed": s.eval_seed,
                            "tasks": list(s.tasks), "policies": list(s.policies),
                            "demos": str(s.demos), "camera_demos": str(s.camera_demos),
                            "demo_episodes": s.demo_episodes, "demo_seed": s.demo_seed,
                            "eval_batch_size": s.eval_batch_size, "threads": s.threads},
               "machine": {"cpus": os.cpu_count(), "threads": s.threads, "device": "cpu"},
               "configs": {f"{p}/{k}": {"name": c.name, "summary": c.summary,
                                        "options": c.options} for (p, k), c in CONFIGS.items()},
               "runs": rows, "not_run": missing,
               "table1": [r for t in s.tasks for r in table1_rows(t)],
               "provenance": provenance()}
    out = Path(s.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text(out / "lerobot_policies.md", markdown(s, rows, missing))
    plot(s, rows, out / "lerobot_policies.png")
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
    """``N`` (every run), or ``[task:]policy=N`` entries separated by commas."""
    found: dict[tuple[str, str], int] = {}
    if not text:
        return found
    for entry in text.split(","):
        key, _, value = entry.strip().rpartition("=")
        task, _, policy = key.rpartition(":")
        try:
            number = int(value)
        except ValueError:
            number = 0
        tasks = [task] if task else list(SETUPS)
        policies = [policy] if policy else list(POLICIES)
        if number < 1 or (task and task not in SETUPS) or (policy and policy not in POLICIES):
            raise NdpError(f"{option}: bad entry {entry.strip()!r}; give N or [TASK:]POLICY=N "
                           f"with N >= 1, TASK in {','.join(SETUPS)}, POLICY in "
                           f"{','.join(POLICIES)}")
        found.update({(t, p): number for t in tasks for p in policies})
    return found


def build_parser() -> argparse.ArgumentParser:
    """The options of ``tools/lerobot_policies.py``."""
    p = _Parser(prog="lerobot_policies", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/lerobot_policies", help="results folder")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes (100)")
    p.add_argument("--eval-seed", type=int, default=DEFAULT_EVAL_SEED,
                   help=f"seed of evaluation episode 0 (default {DEFAULT_EVAL_SEED})")
    p.add_argument("--tasks", default=",".join(SETUPS), help="throw (state), pick (camera)")
    p.add_argument("--policies", default=",".join(POLICIES), help="ndp,act,diffusion")
    p.add_argument("--steps", default=None,
                   help="training steps: N, or [TASK:]POLICY=N,... (default: DEFAULT_BUDGETS)")
    p.add_argument("--batch-size", default=None,
                   help="training batch size: N, or [TASK:]POLICY=N,...")
    p.add_argument("--demos", default="datasets/demos", help="state sets (<demos>/<task>)")
    p.add_argument("--camera-demos", default="datasets/demos_video",
                   help="camera sets (<camera-demos>/<task>)")
    p.add_argument("--demo-episodes", type=int, default=100, help="demonstrations per set")
    p.add_argument("--demo-seed", type=int, default=0, help="seed of collection attempt 0")
    p.add_argument("--eval-batch-size", type=int, default=10,
                   help="lerobot-eval's parallel environments (does not change the seeds)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per step")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    return p


def settings_from(argv: list[str] | None) -> Settings:
    """Parse and check the options (one-line :class:`NdpError` for a bad value)."""
    args = build_parser().parse_args(argv)
    for name in ("episodes", "demo_episodes", "eval_batch_size", "threads"):
        if getattr(args, name) < 1:
            raise NdpError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0 or args.demo_seed < 0 or args.eval_seed < 0:
        raise NdpError("seeds must be >= 0")
    return Settings(out=Path(args.out), seed=args.seed, episodes=args.episodes,
                    eval_seed=args.eval_seed, tasks=_names(args.tasks, tuple(SETUPS), "--tasks"),
                    policies=_names(args.policies, POLICIES, "--policies"),
                    steps=parse_budget(args.steps, "--steps"),
                    batch_size=parse_budget(args.batch_size, "--batch-size"),
                    demos=Path(args.demos), camera_demos=Path(args.camera_demos),
                    demo_episodes=args.demo_episodes, demo_seed=args.demo_seed,
                    eval_batch_size=args.eval_batch_size, threads=args.threads,
                    dry_run=args.dry_run)


def dry_run(s: Settings) -> None:
    """Print every step's command; a finished step is marked ``# finished:``."""
    for task in s.tasks:
        mark = "# finished: " if dataset_done(s, task) else ""
        command = dataset_command(s, task, resume=not mark and s.dataset(task).exists())
        print(f"{mark}ndp-il {' '.join(map(shlex.quote, command))}")
    for task in s.tasks:
        for policy in s.policies:
            steps, _ = s.budget(task, policy)
            done = trained_steps(s, task, policy)
            if 0 < done < steps:
                print(f"# resume at step {done}: {shown(resume_command(s, task, policy))}")
            mark = "# finished: " if done >= steps else ""
            print(f"{mark}{shown(train_command(s, task, policy))}")
            mark = "# finished: " if _eval_info(s, task, policy).is_file() else ""
            print(f"{mark}{shown(eval_command(s, task, policy))}")


def run(s: Settings) -> dict[tuple[str, str], str]:
    """Every step of the grid, one at a time; the failed runs and their one-line errors."""
    failures: dict[tuple[str, str], str] = {}
    runs = [(t, p) for t in s.tasks for p in s.policies]
    began = time.perf_counter()
    for task in s.tasks:
        try:
            ensure_dataset(s, task)
        except NdpError as err:
            print(f"failed: {err}", file=sys.stderr, flush=True)
            failures.update({(task, p): "no dataset" for p in s.policies})
    for index, (task, policy) in enumerate(runs, 1):
        if (task, policy) in failures:
            continue
        print(f"[{index}/{len(runs)}] {task}/{policy} "
              f"({(time.perf_counter() - began) / 60:.1f} min so far)", flush=True)
        try:
            check_record(s, task, policy)
            train(s, task, policy)
            evaluate(s, task, policy)
        except NdpError as err:
            print(f"failed: {err}", file=sys.stderr, flush=True)
            failures[(task, policy)] = "failed: see its logs"
        write_report(s, failures)
    return failures


def main(argv: list[str] | None = None) -> int:
    """The command line: collect, train, evaluate, report (``--help``)."""
    try:
        s = settings_from(argv)
        if s.dry_run:
            dry_run(s)
            return 0
        failures = run(s)
        write_report(s, failures)
    except NdpError as err:
        print(f"lerobot_policies: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lerobot_policies: interrupted; run the same command again to continue",
              file=sys.stderr)
        return 130
    out = Path(s.out)
    print(f"wrote {out / 'results.json'}, {out / 'lerobot_policies.md'}, "
          f"{out / 'lerobot_policies.png'}", flush=True)
    if failures:
        print(f"lerobot_policies: {len(failures)} of {len(s.tasks) * len(s.policies)} runs "
              f"failed (their logs say why)", file=sys.stderr)
        return 1
    return 0
