"""Training from scratch with SB3's PPO: checkpoints, exact resume, metrics, a progress bar.

Notation as in :mod:`ndp_il.rl`: ``k`` sub-steps per chunk, one *update* = one PPO rollout
of ``n_steps`` samples (control steps) followed by ``n_epochs`` epochs of minibatches.

:func:`train_rl` builds :class:`~ndp_il.rl.chunk_env.ChunkEnv` in a ``DummyVecEnv`` inside
``VecNormalize`` (observation ``s`` and return normalisation), and SB3's ``PPO`` with
:class:`~ndp_il.rl.policies.ChunkPolicy` and :class:`~ndp_il.rl.settings.RLSettings`. The run
folder holds:

- ``settings.json``: the resolved settings, the commands that ran it, provenance;
- ``metrics.csv``: one row per update: ``update, steps, episodes, success_rate,
  mean_return`` (over the last 100 finished episodes: the task's success rule and return),
  ``training_return`` (the reward PPO saw, stale where it is), SB3's losses (``loss,
  policy_loss, value_loss, entropy_loss, approx_kl, clip_fraction, std``) and ``time_s``;
- ``eval.csv``: the periodic validation (``steps, success_rate, mean_return, episodes``):
  the deterministic policy (the Gaussian's mean) on ``eval_episodes`` validation episodes
  (seeds :data:`~ndp_il.rl.acting.VALIDATION_SEED` ``+ i``) with the training statistics
  frozen, at step 0, after the first update at or past every multiple of ``eval_every``
  control steps (every sub-step one step) and at the end;
- ``checkpoint/``: ``model.zip`` (SB3: weights and optimiser), ``vecnormalize.pkl`` (the
  statistics) and ``state.pkl`` (the RNG states of torch, NumPy and Python, each env's
  :meth:`~ndp_il.rl.chunk_env.ChunkEnv.snapshot`, VecNormalize's running returns, SB3's last
  observation, the metrics' episode window), written every ``checkpoint_every`` updates and
  at the end (swapped in whole: :func:`ndp_il.core.atomic.atomic_output`);
- ``tensorboard/`` (only where the ``tensorboard`` package is importable; nothing, and no
  message, otherwise): the same numbers as TensorBoard scalars against the control steps:
  ``rollout/success_rate``, ``rollout/mean_return``, ``rollout/training_return``,
  ``rollout/episodes`` and ``time/time_s`` of every metrics row, every ``train/`` value SB3
  logged in the update (its losses, ``approx_kl``, ``clip_fraction``, ``std``,
  ``explained_variance``, ...) and ``eval/success_rate``, ``eval/mean_return`` of every
  validation row (:data:`BOARD_TAGS`).

A stopped or killed run resumes (``resume=True``, the same settings; other ones are refused in
one line) from its checkpoint: the envs replay their episodes, the RNGs continue, and
``metrics.csv`` and ``eval.csv`` drop rows after the checkpoint, so on CPU the resumed run
ends with the weights, metrics and validation rows of the uninterrupted one (validation puts
the RNG states back, so it never changes what training does). The resumed run's TensorBoard
file starts by purging the scalars after the checkpoint's step (TensorBoard's restart
marker), so TensorBoard too shows each step once.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import pickle
import random
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ndp_il.core.atomic import FOLDER, atomic_output, record_written, replace_text
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.core.provenance import provenance
from ndp_il.rl.settings import RLSettings

CHECKPOINT = "checkpoint"
"""The checkpoint folder of a run."""
EVAL_COLUMNS: tuple[str, ...] = ("steps", "success_rate", "mean_return", "episodes")
"""The columns of ``eval.csv``."""
METRICS_COLUMNS: tuple[str, ...] = (
    "update", "steps", "episodes", "success_rate", "mean_return", "training_return", "loss",
    "policy_loss", "value_loss", "entropy_loss", "approx_kl", "clip_fraction", "std", "time_s")
"""The columns of ``metrics.csv``."""
_SB3_LOSSES = {"loss": "train/loss", "policy_loss": "train/policy_gradient_loss",
               "value_loss": "train/value_loss", "entropy_loss": "train/entropy_loss",
               "approx_kl": "train/approx_kl", "clip_fraction": "train/clip_fraction",
               "std": "train/std"}
WINDOW = 100
"""Episodes the success rate and mean return of a metrics row average over."""
TENSORBOARD = "tensorboard"
"""The TensorBoard folder of a run (written only where ``tensorboard`` is importable)."""
_WRITTEN = ("settings.json", "metrics.csv", "eval.csv")  # the run's files, for overwrite
BOARD_TAGS: dict[str, str] = {
    "success_rate": "rollout/success_rate", "mean_return": "rollout/mean_return",
    "training_return": "rollout/training_return", "episodes": "rollout/episodes",
    "time_s": "time/time_s"}
"""The TensorBoard tag of each metrics column it shows (SB3's ``train/`` values keep SB3's
names; a validation row is ``eval/success_rate`` and ``eval/mean_return``)."""


class _StoppedAfterCheckpointError(Exception):
    """Raised by the callback after a checkpoint when a run is asked to stop there."""


class _Board:
    """A run's TensorBoard scalars in ``OUT/tensorboard``; nothing without ``tensorboard``."""

    def __init__(self) -> None:
        self.writer: Any = None

    def open(self, folder: Path, resumed_at: int | None = None) -> None:
        """Start an events file (a resume first purges the steps after ``resumed_at``)."""
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is not installed: metrics.csv alone
            return
        self.writer = SummaryWriter(str(folder), purge_step=None if resumed_at is None
                                    else resumed_at + 1)

    def add(self, scalars: dict[str, Any], step: int) -> None:
        """Write ``{tag: value}`` at ``step`` (None values are left out) and flush."""
        if self.writer is None:
            return
        for tag, value in scalars.items():
            if value is not None:
                self.writer.add_scalar(tag, float(value), global_step=int(step))
        self.writer.flush()

    def close(self) -> None:
        """Close the events file."""
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def make_vec_env(settings: RLSettings, n_envs: int = 1, env_kwargs: dict | None = None):
    """``VecNormalize(DummyVecEnv([ChunkEnv, ...]))`` of a resolved ``settings``."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from ndp_il.rl.chunk_env import NORMALISED_KEYS, ChunkEnv

    def factory(rank: int):
        return lambda: ChunkEnv(settings.task, settings.k, settings.stale_reward,
                                settings.seed, rank, **(env_kwargs or {}))

    venv = DummyVecEnv([factory(i) for i in range(n_envs)])
    return VecNormalize(venv, norm_obs=True, norm_reward=True, norm_obs_keys=NORMALISED_KEYS,
                        gamma=settings.gamma)


def policy_kwargs(settings: RLSettings) -> dict[str, Any]:
    """The :class:`~ndp_il.rl.policies.ChunkPolicy` keywords of resolved ``settings``."""
    s = settings
    return {"algo": s.algo, "task": s.task, "k": s.k, "critic_heads": s.critic_heads,
            "dmp": {"m": s.m, "n_basis": s.n_basis, "alpha_z": s.alpha_z, "alpha_x": s.alpha_x,
                    "tau": s.tau, "w_scale": s.w_scale, "kernel": s.kernel,
                    "mode": s.dmp_mode},
            "net_arch": {"pi": [s.hidden, s.hidden], "vf": [s.hidden, s.hidden]},
            "activation_fn": torch.nn.Tanh, "log_std_init": s.log_std_init,
            "optimizer_kwargs": {"eps": s.adam_eps}}


def _device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise OptionError(f"{param('device', 'cuda')}: no CUDA device here")
    return name


def new_model(settings: RLSettings, venv: Any) -> Any:
    """A fresh SB3 PPO with :class:`~ndp_il.rl.policies.ChunkPolicy` on ``venv``."""
    from stable_baselines3 import PPO

    from ndp_il.rl.policies import ChunkPolicy

    s = settings
    return PPO(ChunkPolicy, venv, learning_rate=s.learning_rate, n_steps=s.n_steps,
               batch_size=s.batch_size, n_epochs=s.n_epochs, gamma=s.gamma,
               gae_lambda=s.gae_lambda, clip_range=s.clip_range, ent_coef=s.ent_coef,
               vf_coef=s.vf_coef, max_grad_norm=s.max_grad_norm, seed=s.seed,
               device=_device(s.device), verbose=0, policy_kwargs=policy_kwargs(s))


def _settings_record(settings: RLSettings) -> dict[str, Any]:
    record = settings.to_dict()
    record.pop("checkpoint_every")  # bookkeeping: a resume may checkpoint at another rate
    return record


def check_resume(out: Path, settings: RLSettings) -> dict[str, Any]:
    """The run record of ``out`` if it may be resumed with ``settings``, else one line.

    Raises:
        NdpError: No run or checkpoint in ``out``.
        OptionError: Settings that differ from the run's.
    """
    path = out / "settings.json"
    if not path.is_file() or not (out / CHECKPOINT / "state.pkl").is_file():
        raise NdpError(f"cannot resume {out}: no RL run with a checkpoint there")
    record = json.loads(path.read_text())
    started, given = record["settings"], _settings_record(settings)
    differ = [name for name in given if started.get(name) != given[name]]
    if differ:
        shown = ", ".join(f"{param(n)} {started.get(n)!r} (given {given[n]!r})"
                          for n in differ)
        raise OptionError(f"cannot resume {out} with other options: it was started with "
                          f"{shown}")
    return record


def train_rl(task: str, algo: str, steps: int, seed: int, out: str | os.PathLike, *,
             resume: bool = False, overwrite: bool = False, progress: bool = True,
             command: str | None = None, n_envs: int = 1, env_kwargs: dict | None = None,
             stop_after_updates: int | None = None, **options: Any) -> dict[str, Any]:
    """Train ``algo`` on ``task`` for ``steps`` control steps from scratch (or resume).

    Args:
        task: A task name.
        algo: ``ndp``, ``ppo-multi`` or ``ppo``.
        steps: Control steps in total (whole updates: rounded up to ``n_steps``).
        seed: Seeds torch, NumPy, Python and every episode.
        out: The run folder (see the module docstring).
        resume: Continue the run in ``out`` from its checkpoint (the same options).
        overwrite: Replace an existing run (built beside it, swapped in at the end).
        progress: Show a progress bar (steps, success, return).
        command: The command line recorded (default: the library call).
        n_envs: Parallel envs (a ``DummyVecEnv``).
        env_kwargs: Passed to the task's env (tests: ``max_steps``).
        stop_after_updates: Stop right after the checkpoint of this update (tests: a
            killed run).
        **options: Further :class:`~ndp_il.rl.settings.RLSettings` fields (``k``,
            ``critic_heads``, ``fresh_reward``, ``n_steps``, ``batch_size``, ...).

    Returns:
        ``{"out", "steps", "updates", "metrics"}``: the last metrics row.

    Raises:
        NdpError / OptionError: Bad options (before anything is written), a refused resume.
    """
    settings = RLSettings.from_dict({"task": task, "algo": algo, "steps": steps, "seed": seed,
                                     **options}).resolved()
    final = Path(out)
    command = command or f"train_rl({task!r}, {algo!r}, steps={steps}, seed={seed})"
    if resume:
        record = check_resume(final, settings)
        if record.get("env_kwargs") != (env_kwargs or None) or record["n_envs"] != n_envs:
            raise OptionError(f"cannot resume {final} with other options: it was started "
                              f"with env options {record.get('env_kwargs')} and "
                              f"{record['n_envs']} envs")
    elif final.exists() and (not final.is_dir() or any(final.iterdir())) and not overwrite:
        raise OptionError(f"output {final} already exists (pass {param('resume', True)} to "
                          f"continue it or {param('overwrite', True)} to replace it)")
    else:
        record = None
    replacing = not resume and final.exists()
    folder = atomic_output(final, overwrite=True, kind=FOLDER) if replacing else \
        contextlib.nullcontext(final)
    with folder as run_dir:
        run_dir = Path(run_dir)
        return _train(settings, run_dir, record, command, progress, n_envs, env_kwargs,
                      stop_after_updates, final)


def _train(settings: RLSettings, run_dir: Path, record: dict | None, command: str,
           progress: bool, n_envs: int, env_kwargs: dict | None, stop_after: int | None,
           final: Path) -> dict[str, Any]:
    torch.set_num_threads(1)
    venv = make_vec_env(settings, n_envs, env_kwargs)
    board, callback = _Board(), None
    t0 = time.time()
    try:
        if record is None:
            random.seed(settings.seed)
            np.random.seed(settings.seed)
            torch.manual_seed(settings.seed)
            run_dir.mkdir(parents=True, exist_ok=True)
            record_written(run_dir, files=_WRITTEN, folders=(CHECKPOINT, TENSORBOARD))
            record = {"settings": _settings_record(settings), "commands": [command],
                      "provenance": provenance(), "n_envs": n_envs,
                      "env_kwargs": env_kwargs or None}
            model = new_model(settings, venv)
            window: dict[str, Any] = {"episodes": 0, "success": [], "return": [],
                                      "training": [], "wall_time_s": 0.0}
            with open(run_dir / "metrics.csv", "w", newline="") as f:
                csv.writer(f).writerow(METRICS_COLUMNS)
            with open(run_dir / "eval.csv", "w", newline="") as f:
                csv.writer(f).writerow(EVAL_COLUMNS)
            board.open(run_dir / TENSORBOARD)
            if settings.eval_every:
                _write_eval(run_dir, model, settings, env_kwargs, board)
        else:
            record["commands"] = [*record["commands"], command]
            record["resumes"] = [*record.get("resumes", []), provenance()]  # its commit too
            # a run started before runs had a TensorBoard folder: overwrite may replace it
            record_written(run_dir, files=_WRITTEN, folders=(CHECKPOINT, TENSORBOARD))
            model, window = _load_checkpoint(run_dir, venv, settings)
            board.open(run_dir / TENSORBOARD, resumed_at=int(model.num_timesteps))
        replace_text(run_dir / "settings.json", json.dumps(record, indent=2) + "\n")
        callback = _callback(settings, run_dir, window, progress, stop_after, t0, final,
                             env_kwargs, board)
        remaining = settings.steps - int(model.num_timesteps)
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=callback,
                        reset_num_timesteps=False, log_interval=None)
            callback.after_update()
            evaluated = read_eval(run_dir)
            if settings.eval_every and (not evaluated or int(evaluated[-1]["steps"])
                                        != int(model.num_timesteps)):
                _write_eval(run_dir, model, settings, env_kwargs, board)  # the final policy
            _save_checkpoint(model, run_dir, callback.window_state())
    except _StoppedAfterCheckpointError:
        pass
    finally:
        if callback is not None:
            callback.close()
        board.close()
        venv.close()
    rows = read_metrics(run_dir)
    return {"out": str(final), "steps": int(model.num_timesteps),
            "updates": len(rows), "metrics": rows[-1] if rows else {}}


def read_metrics(run_dir: str | os.PathLike) -> list[dict[str, str]]:
    """The rows of a run's ``metrics.csv`` (strings, as written)."""
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def checkpoint_steps(run_dir: str | os.PathLike) -> int | None:
    """The control steps a run's checkpoint holds, where a resume starts (None: no checkpoint)."""
    path = Path(run_dir) / CHECKPOINT / "state.pkl"
    try:
        with open(path, "rb") as f:
            return int(pickle.load(f)["num_timesteps"])  # noqa: S301 - our own checkpoint
    except (OSError, pickle.UnpicklingError, EOFError, KeyError, TypeError, ValueError):
        return None


def training_commits(run_dir: str | os.PathLike) -> list[str]:
    """The commits that trained a run: its start's, then each resume's new one (none: unknown)."""
    path = Path(run_dir) / "settings.json"
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    records = [record.get("provenance") or {}, *(record.get("resumes") or [])]
    return list(dict.fromkeys(r["commit"] for r in records if r.get("commit")))


def read_eval(run_dir: str | os.PathLike) -> list[dict[str, str]]:
    """The rows of a run's ``eval.csv`` (strings, as written; none for a run without one)."""
    path = Path(run_dir) / "eval.csv"
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _write_eval(run_dir: Path, model: Any, settings: RLSettings, env_kwargs: dict | None,
                board: _Board) -> dict[str, float]:
    """Validate the current policy (:func:`ndp_il.rl.acting.validate`); append its row."""
    from ndp_il.rl.acting import validate

    result = validate(model.policy, model.get_env(), settings.task, settings.eval_episodes,
                      max_steps=(env_kwargs or {}).get("max_steps"))
    row = {**result, "steps": int(model.num_timesteps)}
    with open(run_dir / "eval.csv", "a", newline="") as f:
        csv.writer(f).writerow([_cell(row[c]) for c in EVAL_COLUMNS])
    board.add({"eval/success_rate": row["success_rate"],
               "eval/mean_return": row["mean_return"]}, row["steps"])
    return result


def _callback(settings: RLSettings, run_dir: Path, window: dict[str, Any], progress: bool,
              stop_after: int | None, t0: float, final: Path,
              env_kwargs: dict | None = None, board: _Board | None = None) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    batch_steps = None
    board = board or _Board()

    class RLCallback(BaseCallback):
        """Episode window, one metrics row per update, checkpoints, the progress bar."""

        def __init__(self) -> None:
            super().__init__()
            self.episodes = int(window["episodes"])
            self.success = deque(window["success"], maxlen=WINDOW)
            self.returns = deque(window["return"], maxlen=WINDOW)
            self.training = deque(window["training"], maxlen=WINDOW)
            self.wall = float(window["wall_time_s"])
            self.bar: Any = None
            self.written = -1
            self.validation: dict[str, float] | None = None

        def window_state(self) -> dict[str, Any]:
            return {"episodes": self.episodes, "success": list(self.success),
                    "return": list(self.returns), "training": list(self.training),
                    "wall_time_s": self.wall + time.time() - t0}

        def _on_training_start(self) -> None:
            nonlocal batch_steps
            batch_steps = self.model.n_steps * self.model.n_envs
            self.written = int(self.model.num_timesteps) // batch_steps
            if progress and self.bar is None:
                from ndp_il.core.progress import progress_bar

                self.bar = progress_bar(total=settings.steps, initial=self.model.num_timesteps,
                                        desc=f"rl {settings.algo} {settings.task}",
                                        unit="step", mininterval=5.0)

        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                if done and "episode" in info:
                    self.episodes += 1
                    self.success.append(float(info["episode"]["s"]))
                    self.returns.append(float(info["episode"]["r"]))
                    self.training.append(float(info.get("training_return", np.nan)))
            if self.bar is not None:
                self.bar.update(min(settings.steps, self.num_timesteps) - self.bar.n)
            return True

        def _on_rollout_start(self) -> None:
            updates = self.after_update()
            if updates and updates % settings.checkpoint_every == 0:
                _save_checkpoint(self.model, run_dir, self.window_state())
                if stop_after is not None and updates >= stop_after:
                    raise _StoppedAfterCheckpointError

        def after_update(self) -> int:
            """Write the metrics row of an update just finished; return the update count."""
            updates = int(self.model.num_timesteps) // batch_steps
            if updates <= self.written:
                return 0
            self.written = updates
            logged = self.model.logger.name_to_value
            row = {"update": updates, "steps": int(self.model.num_timesteps),
                   "episodes": self.episodes,
                   "success_rate": _mean(self.success), "mean_return": _mean(self.returns),
                   "training_return": _mean(self.training),
                   **{name: float(logged[key]) for name, key in _SB3_LOSSES.items()
                      if key in logged},
                   "time_s": round(self.wall + time.time() - t0, 1)}
            with open(run_dir / "metrics.csv", "a", newline="") as f:
                csv.writer(f).writerow([_cell(row.get(c)) for c in METRICS_COLUMNS])
            board.add({**{tag: row[column] for column, tag in BOARD_TAGS.items()},
                       **{key: value for key, value in logged.items()
                          if key.startswith("train/")}},
                      row["steps"])
            every, steps = settings.eval_every, int(self.model.num_timesteps)
            if every and steps // every > (steps - batch_steps) // every:
                self.validation = _write_eval(run_dir, self.model, settings, env_kwargs,
                                              board)
            if self.bar is not None:
                shown = {"val": _cell(self.validation["success_rate"], 2)} \
                    if self.validation else {}
                self.bar.set_postfix(success=_cell(row["success_rate"], 2),
                                     ret=_cell(row["mean_return"], 1), **shown)
            return updates

        def close(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return RLCallback()


def _mean(values: Any) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _cell(value: Any, digits: int | None = None) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.{digits}f}" if digits is not None else repr(value)
    return str(value)


def _save_checkpoint(model: Any, run_dir: Path, window: dict[str, Any]) -> None:
    """Write ``checkpoint/`` (model, statistics, RNGs, env snapshots), swapped in whole."""
    vecnorm = model.get_env()
    state = {"num_timesteps": int(model.num_timesteps), "window": window,
             "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
                     "python": random.getstate()},
             "envs": vecnorm.env_method("snapshot"),
             "returns": np.array(vecnorm.returns, copy=True),
             "last_obs": model._last_obs, "last_episode_starts": model._last_episode_starts}
    with atomic_output(run_dir / CHECKPOINT, overwrite=True, kind=FOLDER) as tmp:
        tmp.mkdir()
        model.save(tmp / "model.zip")
        vecnorm.save(str(tmp / "vecnormalize.pkl"))
        with open(tmp / "state.pkl", "wb") as f:
            pickle.dump(state, f)


def _drop_rows_after(run_dir: Path, steps: int) -> None:
    """Keep the metrics and eval rows up to ``steps`` (a resume drops what followed them)."""
    for name, columns, rows in (("metrics.csv", METRICS_COLUMNS, read_metrics(run_dir)),
                                ("eval.csv", EVAL_COLUMNS, read_eval(run_dir))):
        kept = [r for r in rows if int(r["steps"]) <= steps]
        if len(kept) == len(rows):
            continue
        with open(run_dir / name, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(columns)
            writer.writerows([[r[c] for c in columns] for r in kept])


def _load_checkpoint(run_dir: Path, venv: Any, settings: RLSettings) -> tuple[Any, dict]:
    """The model (on ``venv``, restored exactly) and the metrics window of the checkpoint."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    folder = run_dir / CHECKPOINT
    with open(folder / "state.pkl", "rb") as f:
        state = pickle.load(f)  # noqa: S301 - our own checkpoint
    loaded = VecNormalize.load(str(folder / "vecnormalize.pkl"), venv.venv)
    loaded.training = True
    model = PPO.load(folder / "model.zip", env=loaded, device=_device(settings.device))
    if len(state["envs"]) != loaded.num_envs:
        raise NdpError(f"cannot resume {run_dir}: its checkpoint has {len(state['envs'])} "
                       f"envs, not {loaded.num_envs}")
    for rank, snapshot in enumerate(state["envs"]):
        loaded.env_method("restore", snapshot, indices=[rank])
    loaded.returns = state["returns"]
    model._last_obs = state["last_obs"]
    model._last_episode_starts = state["last_episode_starts"]
    torch.set_rng_state(state["rng"]["torch"])
    np.random.set_state(state["rng"]["numpy"])
    random.setstate(state["rng"]["python"])
    _drop_rows_after(run_dir, state["num_timesteps"])
    return model, state["window"]
