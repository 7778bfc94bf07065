"""DAgger (Ross, Gordon and Bagnell, AISTATS 2011) with the shipped PPO experts.

Notation: ``s`` observation, ``a`` action; ``pi*`` the expert (queried in any state),
``pi_k`` the policy of round ``k``; ``beta_k`` the share of steps the expert executes in round
``k``'s rollouts (``beta_k = beta * decay^(k-1)``); ``D`` expert demonstrations,
``E`` rollouts per round, ``R`` rounds after round 0.

Round 0 trains ``pi_0`` by behaviour cloning on ``D`` expert episodes. Round ``k >= 1``
rolls out ``pi_{k-1}``, at each step executing the expert's action with probability
``beta_k`` and the policy's otherwise, labels *every* visited state with the expert's action
``pi*(s)``, appends those ``E`` episodes to the one growing dataset, and trains ``pi_k`` on all
of it. NDP acts exactly as in behaviour cloning (one DMP every ``k`` steps); the expert is
queried at every step, and a step the expert executes becomes the policy's remembered
previous action (:meth:`ndp_il.models.robot_base.RobotPolicy.observe_executed`).

Layout of ``--out``: ``dataset/`` (a LeRobot v3.0 dataset: ``action`` = the expert's label,
``executed_action`` = what the robot did, per frame ``dagger_round`` and ``expert_acted``;
``ndp-il dataset info/plot`` read it), ``round_000/ .. round_R/`` (ordinary checkpoints: each
evaluates with ``ndp-il eval``; the last is the result), ``dagger.json`` (the settings and
each finished round: episodes, expert-labelled steps, validation success) and
``dagger_success.png`` (validation success against expert-labelled steps).

Decisions:

- Each round retrains from scratch on the whole aggregate (the paper's DAgger), not from the
  previous weights: the observation (and action) normaliser is refitted on the grown data,
  and every round is a plain, reproducible ``ndp-il train`` run of the same budget.
- Seeds: the demonstrations reset with ``seed .. seed + D - 1``, round ``k``'s rollouts with
  ``seed + D + (k - 1) E ..`` (all recorded as the dataset's demonstration seeds, so
  ``ndp-il eval`` refuses overlapping evaluation seeds); each round's success is measured on
  *validation* seeds from 2,000,000 (away from Table 1's evaluation seeds from 1,000,000),
  so nothing is chosen on evaluation seeds.
- Every step is restartable: the dataset is extended in a temporary copy and swapped in
  whole, a round's training resumes from its checkpoint, and ``dagger.json`` is written with
  the run's settings before round 0's rollouts and replaced after each finished round; a
  killed run (in any round, round 0's training included) rerun with ``resume=True``
  continues at the first unfinished step.
- A resume may add rounds, never drop finished ones: fewer rounds than the record holds
  would make an earlier round the run's result while later ones stay on disk (as ``ndp-il
  train --resume`` refuses fewer epochs than were trained). Every other setting must be the
  recorded one.
- The run folder is built in place, so it lists what it writes (the dataset, the round
  checkpoints, ``dagger.json``, the curve) in its output manifest
  (:func:`ndp_il.core.atomic.record_written`): ``overwrite`` then replaces a run that
  DAgger wrote, finished or stopped, and still refuses a folder holding files of the user's.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from ndp_il.core.atomic import FOLDER, atomic_output, check_output, record_written, replace_text
from ndp_il.core.errors import NdpError
from ndp_il.core.seeding import check_seed
from ndp_il.training.config import PREVIOUS_ACTIONS

DATASET = "dataset"
RECORD = "dagger.json"
CURVE = "dagger_success.png"
VALIDATION_SEED = 2_000_000
EXECUTED_KEY = "executed_action"
RESUMABLE = ("rounds",)
"""Settings a resumed run may change (more rounds); any other change is refused."""


@dataclass(frozen=True)
class DaggerSettings:
    """Options of a DAgger run (see the module docstring)."""

    model: str
    task: str
    rounds: int = 4
    episodes_per_round: int = 20
    demos: int = 20
    beta: float = 0.5
    beta_decay: float = 0.5
    epochs: int = 30
    batch_size: int = 256
    lr: float = 1e-3
    seed: int = 0
    validation_episodes: int = 20
    validation_seed: int = VALIDATION_SEED
    camera: str | None = None
    expert: str | None = None
    model_config: dict = field(default_factory=dict)
    device: str = "cpu"
    previous_actions: str = "executed"

    def __post_init__(self) -> None:
        problems = []
        for name, low in (("rounds", 0), ("episodes_per_round", 1), ("demos", 1),
                          ("epochs", 1), ("batch_size", 1), ("validation_episodes", 0)):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < low:
                problems.append(f"--{name.replace('_', '-')} must be an integer >= {low}")
        for name in ("beta", "beta_decay"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                problems.append(f"--{name.replace('_', '-')} must be in [0, 1], got {value}")
        if not self.lr > 0:
            problems.append(f"--lr must be > 0, got {self.lr}")
        if self.previous_actions not in PREVIOUS_ACTIONS:
            problems.append(f"--previous-actions must be executed or labels, got "
                            f"{self.previous_actions!r}")
        if problems:
            raise NdpError("; ".join(problems))
        check_seed(self.seed)
        check_seed(self.validation_seed)

    def beta_of(self, round_index: int) -> float:
        """``beta_k``: 1 in round 0 (the expert alone), ``beta decay^(k-1)`` after."""
        return 1.0 if round_index == 0 else self.beta * self.beta_decay ** (round_index - 1)

    def episodes_after(self, round_index: int) -> int:
        """Episodes in the dataset once round ``k``'s rollouts are appended."""
        return self.demos + round_index * self.episodes_per_round

    def first_seed(self, round_index: int) -> int:
        """The reset seed of round ``k``'s first episode."""
        if round_index == 0:
            return self.seed
        return self.seed + self.episodes_after(round_index - 1)


def round_folder(out: Path, round_index: int) -> Path:
    """The checkpoint of round ``k``."""
    return out / f"round_{round_index:03d}"


def _features(spec, camera: str | None, image_shape) -> dict[str, dict]:
    from ndp_il.collection.collect import robot_features

    features = robot_features(spec, camera=camera, image_shape=image_shape)
    features[EXECUTED_KEY] = {"dtype": "float32", "shape": (spec.act_dim,),
                              "names": list(spec.action_names)}
    features["dagger_round"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["expert_acted"] = {"dtype": "bool", "shape": (1,), "names": None}
    return features


class _Rollouts:
    """Labelled episodes of one round: the actor (expert, policy or a beta mix) and labels."""

    def __init__(self, settings: DaggerSettings, expert, policy=None) -> None:
        import numpy as np

        from ndp_il.envs.registry import make_camera_env, make_env, task_spec

        self.settings, self.expert, self.policy = settings, expert, policy
        self.spec = task_spec(settings.task)
        if settings.camera is not None or (policy is not None and policy.uses_images):
            camera = settings.camera if settings.camera is not None else \
                str(policy.camera).removeprefix("observation.images.")
            self.env, self.camera = make_camera_env(settings.task, None, camera)
        else:
            self.env, self.camera = make_env(settings.task), None
        self.record_camera = settings.camera is not None
        shape = None
        if self.record_camera:
            self.env.reset(seed=0)
            shape = tuple(np.asarray(self.env.render()).shape)
        self.features = _features(self.spec, self.camera if self.record_camera else None, shape)

    def episode(self, seed: int, round_index: int) -> dict:
        """Roll one episode out from ``reset(seed)``; its frames for the dataset."""
        import numpy as np
        import torch

        from ndp_il.collection.collect import episode_frames
        from ndp_il.envs.rollout import run_episode

        beta = self.settings.beta_of(round_index)
        rng = np.random.default_rng([self.settings.seed, round_index, seed])
        labels, by_expert = [], []
        learner = None
        if self.policy is not None:
            self.policy.reset()
            learner = self.policy.env_policy(self.env)

        def act(s):
            label = np.asarray(self.expert.act(s), dtype=np.float32)
            labels.append(label)
            chosen = learner is None or rng.random() < beta
            if learner is None:
                by_expert.append(True)
                return label
            mine = learner(s)  # every step: the policy's queue and memory move on
            by_expert.append(bool(chosen))
            if chosen:
                self.policy.observe_executed(torch.as_tensor(label)[None])
                return label
            return mine

        episode = run_episode(self.env, act, seed,
                              success_at_any_step=self.spec.success_at_any_step,
                              stop_after_success=self.spec.stop_after_success,
                              render=self.record_camera)
        frames = episode_frames(episode, self.spec, self.features,
                                self.camera if self.record_camera else None)
        n = len(episode)
        frames[EXECUTED_KEY] = frames["action"]
        frames["action"] = np.stack(labels[:n]).astype(np.float32)
        frames["dagger_round"] = np.full((n, 1), round_index, dtype=np.int64)
        frames["expert_acted"] = np.asarray(by_expert[:n], dtype=bool)[:, None]
        return frames

    def close(self) -> None:
        """Close the env."""
        self.env.close()


def _write_episodes(out: Path, settings: DaggerSettings, frames: list[dict], *,
                    features: dict | None, total_attempts: int) -> None:
    """Write ``frames`` as new episodes: a new dataset, or the old one extended, swapped in."""
    from ndp_il.data.writer import LeRobotWriter
    from ndp_il.envs.registry import task_spec

    spec = task_spec(settings.task)
    root = out / DATASET
    with atomic_output(root, overwrite=root.exists(), kind=FOLDER) as tmp:
        if root.exists():
            shutil.copytree(root, tmp)
            writer = LeRobotWriter.open(tmp)
            if set(writer.user_keys) != set(features):
                raise NdpError(f"cannot resume: {root}'s features differ from this run's "
                               f"(another --camera?)")
        else:
            writer = LeRobotWriter.create(tmp, fps=int(spec.control_hz), features=features,
                                          robot_type=spec.family)
        with writer:
            for episode in frames:
                writer.add_episode(episode, spec.description)
        meta = {"kind": "robot", "task": settings.task, "description": spec.description,
                "seed": settings.seed, "next_attempt": total_attempts,
                "episodes": total_attempts, "policy": "dagger",
                "dagger": {"demos": settings.demos,
                           "episodes_per_round": settings.episodes_per_round}}
        replace_text(tmp / "meta" / "ndp_il.json", json.dumps(meta, indent=2))


def _dataset_episodes(out: Path) -> int:
    from ndp_il.data.reader import read_layout

    root = out / DATASET
    return 0 if not root.exists() else int(read_layout(root).num_episodes)


def _read_record(out: Path) -> dict:
    if not (out / RECORD).is_file():
        raise NdpError(f"cannot resume: {out / RECORD} is missing ({out} is not a DAgger run, "
                       f"or one stopped before it recorded its settings); start it over with "
                       f"--overwrite")
    try:
        record = json.loads((out / RECORD).read_text())
    except (OSError, ValueError) as err:
        raise NdpError(f"cannot resume: {out / RECORD} is unreadable ({err})") from None
    if not isinstance(record, dict) or not isinstance(record.get("rounds", []), list):
        raise NdpError(f"cannot resume: {out / RECORD} is not a DAgger record")
    record.setdefault("rounds", [])
    return record


def _settle(out: Path, settings: DaggerSettings, resume: bool) -> dict:
    """The run's record: a new one, or the resumed one (its settings must match)."""
    if not resume:
        check_output(out, kind=FOLDER)
        return {"settings": asdict(settings), "rounds": []}
    check_output(out, kind=FOLDER, resume=True)
    record = _read_record(out)
    saved = dict(record.get("settings") or {})
    # a setting added after the run was recorded is missing from it: the run had its default
    defaults = {f.name: f.default for f in fields(DaggerSettings)}
    for name, value in asdict(settings).items():
        if name not in RESUMABLE and saved.get(name, defaults[name]) != value:
            raise NdpError(f"--{name.replace('_', '-')} {json.dumps(value)} contradicts the run "
                           f"being resumed ({json.dumps(saved.get(name))})")
    finished = [int(r["round"]) for r in record["rounds"]
                if isinstance(r, dict) and isinstance(r.get("round"), int)]
    if finished and settings.rounds < max(finished):
        raise NdpError(f"--rounds {settings.rounds} is fewer than the {max(finished)} rounds "
                       f"{out} already holds (round {max(finished)} is its result); pass "
                       f"--rounds {max(finished)} or more")
    record["settings"] = asdict(settings)
    return record


def _record_outputs(out: Path, settings: DaggerSettings) -> None:
    """List in ``out``'s output manifest what the run writes there (see the module doc)."""
    record_written(out, files=[RECORD, CURVE],
                   folders=[DATASET, *(round_folder(out, k).name
                                       for k in range(settings.rounds + 1))])


def _save_record(out: Path, record: dict) -> None:
    replace_text(out / RECORD, json.dumps(record, indent=2))


def _trained(folder: Path, epochs: int) -> bool:
    try:
        return int(json.loads((folder / "config.json").read_text()).get("epoch", 0)) >= epochs
    except (OSError, ValueError):
        return False


def run_dagger(out: str | Path, settings: DaggerSettings, *, resume: bool = False,
               overwrite: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run (or continue) DAgger; return the record written to ``dagger.json``.

    With ``overwrite`` the new run is made in a temporary folder beside ``out`` and swapped
    in once finished, so a stopped run leaves the old one as it was.

    Raises:
        NdpError: For bad settings, an existing ``out`` without ``resume`` or ``overwrite``,
            or settings that contradict the resumed run (one line).
    """
    if resume and overwrite:
        raise NdpError("--resume and --overwrite contradict each other: --resume continues "
                       "the run in --out, --overwrite starts it over")
    if overwrite and Path(out).exists():
        check_output(out, overwrite=True, kind=FOLDER)
        with atomic_output(out, overwrite=True, kind=FOLDER) as tmp:
            return _run(tmp, settings, resume=False, progress=progress)
    return _run(Path(out), settings, resume=resume, progress=progress)


def _run(out: Path, settings: DaggerSettings, *, resume: bool, progress: bool) -> dict:
    from ndp_il.evaluation.robots import evaluate_robot_checkpoint
    from ndp_il.experts import load_expert
    from ndp_il.models.registry import model_class
    from ndp_il.training.checkpoint import load_model
    from ndp_il.training.loop import TrainConfig, train

    cls = model_class(settings.model, "robot")
    if settings.camera is None and (cls.requires_images or
                                    settings.model_config.get("inputs") == "image"):
        raise NdpError(f"model {settings.model!r} with image inputs needs the frames recorded: "
                       f"give --camera (e.g. the task's camera)")
    record = _settle(out, settings, resume)
    out.mkdir(parents=True, exist_ok=True)
    _record_outputs(out, settings)
    _save_record(out, record)  # before round 0: a run stopped in it can be resumed
    expert = load_expert(Path(settings.expert) if settings.expert else settings.task,
                         task=settings.task)
    done = {r["round"] for r in record["rounds"]}
    config = TrainConfig(epochs=settings.epochs, batch_size=settings.batch_size,
                         lr=settings.lr, eval_every=settings.epochs, seed=settings.seed,
                         device=settings.device, previous_actions=settings.previous_actions)
    for k in range(settings.rounds + 1):
        if k in done:
            continue
        target = settings.episodes_after(k)
        have = _dataset_episodes(out)
        if have < target:  # this round's episodes are not in the dataset yet
            if have != (settings.episodes_after(k - 1) if k else 0):
                raise NdpError(f"cannot resume: {out / DATASET} holds {have} episodes; round "
                               f"{k} expects {settings.episodes_after(k - 1) if k else 0}")
            policy = None
            if k > 0:
                policy, _, _ = load_model(round_folder(out, k - 1), settings.device)
            rollouts = _Rollouts(settings, expert, policy)
            try:
                first = settings.first_seed(k)
                count = target - have
                frames = []
                bar = _bar(progress, count, f"dagger round {k}: rollouts")
                for i in range(count):
                    frames.append(rollouts.episode(first + i, k))
                    bar.update(1)
                bar.close()
                features = rollouts.features
            finally:
                rollouts.close()
            _write_episodes(out, settings, frames, features=features, total_attempts=target)
        folder = round_folder(out, k)
        if not _trained(folder, settings.epochs):
            metrics = train(settings.model, out / DATASET, folder, config,
                            dict(settings.model_config), resume=folder.exists(),
                            progress=progress)
        else:
            metrics = [json.loads(line) for line in
                       (folder / "metrics.jsonl").read_text().splitlines() if line.strip()]
        success = None
        if settings.validation_episodes:
            report = evaluate_robot_checkpoint(folder, episodes=settings.validation_episodes,
                                               seed=settings.validation_seed, workers=1,
                                               device=settings.device, progress=False)
            success = report["success_rate"]
        record["rounds"].append(_round_record(out, settings, k, metrics, success))
        record["final_checkpoint"] = folder.name
        _save_record(out, record)
        _plot(out, record)
    return record


def _bar(progress: bool, total: int, desc: str):
    from ndp_il.core.progress import progress_bar

    return progress_bar(total=total, desc=desc, unit="ep", disable=not progress)


def _round_record(out: Path, settings: DaggerSettings, k: int, metrics: list[dict],
                  success: float | None) -> dict:
    from ndp_il.data.reader import read_columns, read_layout, vector_frames

    layout = read_layout(out / DATASET)
    rounds = vector_frames(read_columns(layout, ["dagger_round"])["dagger_round"], "int64")
    return {"round": k, "beta": settings.beta_of(k), "episodes": settings.episodes_after(k),
            "expert_labelled_steps": int((rounds.reshape(-1) <= k).sum()),
            "checkpoint": round_folder(out, k).name,
            "first_train_loss": metrics[0]["train_loss"] if metrics else None,
            "train_loss": metrics[-1]["train_loss"] if metrics else None,
            "validation_success": success,
            "validation_seeds": [settings.validation_seed,
                                 settings.validation_seed + settings.validation_episodes]}


def _plot(out: Path, record: dict) -> None:
    from matplotlib.figure import Figure

    rounds = [r for r in record["rounds"] if r["validation_success"] is not None]
    if not rounds:
        return
    fig = Figure(figsize=(5.5, 3.6))
    ax = fig.subplots()
    ax.plot([r["expert_labelled_steps"] for r in rounds],
            [r["validation_success"] for r in rounds], "o-")
    for r in rounds:
        ax.annotate(f"round {r['round']}", (r["expert_labelled_steps"], r["validation_success"]),
                    fontsize=7, textcoords="offset points", xytext=(3, 3))
    s = record["settings"]
    ax.set(xlabel="expert-labelled steps", ylabel="validation success", ylim=(-0.05, 1.05),
           title=f"DAgger: {s['model']} on {s['task']}, seed {s['seed']}")
    fig.tight_layout()
    fig.savefig(out / CURVE, format="png", dpi=100)
