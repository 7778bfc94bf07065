"""Collect demonstrations from a policy (the PPO experts) into a LeRobot v3.0 dataset.

Notation: observation ``s`` (float32, the task's ``obs_dim``), action ``a`` (``act_dim``),
reward ``r``, success flag; an episode ``i`` is reset with seed ``seed + i`` (``i`` counts
attempts, failed ones included, so a resumed collection reproduces an uninterrupted one).

Per frame: ``observation.state`` = ``s_t``, ``action`` = ``a_t``, ``next.reward`` = ``r_t``,
``next.success`` = success after the step, ``next.done`` = last frame of the episode,
``episode_seed``; with ``video`` also ``observation.images.<camera>`` (an (H, W, 3) uint8 image
stream, stored as lossless PNG frames). The task string is the task's description.

Interrupt safety: the dataset is flushed (parquet files closed, ``info.json``/``stats.json``
written) after every ``flush_every`` episodes and whenever the collection stops: Ctrl-C
(SIGINT) or a kill (SIGTERM, turned into the same clean stop) leaves a loadable dataset holding
every completed episode; ``resume`` continues to the requested count. With the background
writer (the default where the platform can fork, :mod:`ndp_il.data.writer_process`) the
periodic flushes are queued, not waited for (the worker performs them in order), and even a
SIGKILL of the collecting process loses no completed episode: the worker flushes what it was
sent when its pipe closes. ``resume`` reconciles ``meta/ndp_il.json`` with the data (the
seeds of episodes written after its last update are read back from the data files). In
process (``background_writer=False``), a SIGKILL can lose the (at most ``flush_every - 1``)
episodes since the last flush.
``meta/ndp_il.json`` records the task, seed, the next attempt index and every episode's seed.
"""

from __future__ import annotations

import json
import shutil
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ndp_il.atomic import check_writable, replace_text
from ndp_il.data.reader import read_columns, read_layout, vector_frames
from ndp_il.data.writer import LeRobotWriter
from ndp_il.data.writer_process import BackgroundWriter, fork_available
from ndp_il.envs.registry import make_env, task_spec
from ndp_il.errors import NdpError

PROJECT_META = "meta/ndp_il.json"
Policy = Callable[[np.ndarray], np.ndarray]


def robot_features(obs_dim: int, act_dim: int, camera: str | None = None,
                   image_shape: tuple[int, int, int] | None = None) -> dict[str, dict]:
    """LeRobot features of a collected robot dataset."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (obs_dim,), "names": None},
        "action": {"dtype": "float32", "shape": (act_dim,), "names": None},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "episode_seed": {"dtype": "int64", "shape": (1,), "names": None},
    }
    if camera is not None:
        features[f"observation.images.{camera}"] = {
            "dtype": "image", "shape": tuple(image_shape), "names": ["height", "width", "channels"]}
    return features


@dataclass
class Episode:
    """The frames of one rolled-out episode."""

    seed: int
    success_at_any_step: bool = False
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    images: list[np.ndarray] = field(default_factory=list)

    @property
    def success(self) -> bool:
        """Success at the last step (Jaco), or at any step (Meta-World, as its evaluation)."""
        if not self.successes:
            return False
        return any(self.successes) if self.success_at_any_step else self.successes[-1]

    def frames(self, camera: str | None) -> dict[str, np.ndarray]:
        """Arrays for :meth:`LeRobotWriter.add_episode`."""
        n = len(self.actions)
        done = np.zeros((n, 1), dtype=bool)
        done[-1] = True
        frames = {
            "observation.state": np.asarray(self.states, dtype=np.float32),
            "action": np.asarray(self.actions, dtype=np.float32),
            "next.reward": np.asarray(self.rewards, dtype=np.float32)[:, None],
            "next.success": np.asarray(self.successes, dtype=bool)[:, None],
            "next.done": done,
            "episode_seed": np.full((n, 1), self.seed, dtype=np.int64),
        }
        if camera is not None:
            frames[f"observation.images.{camera}"] = np.asarray(self.images, dtype=np.uint8)
        return frames


def rollout_episode(env, policy: Policy, seed: int, *, max_steps: int,
                    stop_after_success: int | None, render: bool = False,
                    success_at_any_step: bool = False) -> Episode:
    """Run one episode of ``policy`` in ``env`` from ``reset(seed=seed)``.

    Args:
        env: a gymnasium env of the tasks registry.
        policy: maps an observation to an action.
        seed: reset seed.
        max_steps: at most this many steps.
        stop_after_success: end the episode this many steps after the first success
            (None: run to the end).
        render: also record ``env.render()`` frames.
        success_at_any_step: how :attr:`Episode.success` is judged.
    """
    obs, _ = env.reset(seed=seed)
    episode = Episode(seed=seed, success_at_any_step=success_at_any_step)
    first_success = None
    for step in range(max_steps):
        if render:
            episode.images.append(env.render())
        action = np.asarray(policy(obs), dtype=np.float32).reshape(env.action_space.shape)
        if not np.isfinite(action).all():
            raise NdpError(f"the policy returned a non-finite action at step {step}")
        episode.states.append(obs)
        episode.actions.append(action)
        obs, reward, terminated, truncated, info = env.step(action)
        episode.rewards.append(float(reward))
        episode.successes.append(bool(info.get("is_success", False)))
        if episode.successes[-1] and first_success is None:
            first_success = step
        if terminated or truncated:
            break
        if stop_after_success is not None and first_success is not None \
                and step - first_success >= stop_after_success:
            break
    return episode


def _episode_seeds_on_disk(root: Path) -> list[int]:
    """The ``episode_seed`` of every episode in the dataset's data files, by episode index."""
    layout = read_layout(root)
    columns = read_columns(layout, ["episode_index", "episode_seed"])
    episode = columns["episode_index"].to_numpy()
    seed = vector_frames(columns["episode_seed"], "int64").reshape(-1)
    first = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])  # frames are in order
    return [int(s) for s in seed[first]]


def _reconcile_meta(root: Path, meta: dict, total_episodes: int) -> None:
    """Bring ``meta/ndp_il.json``'s bookkeeping up to the episodes actually on disk.

    The background writer flushes every episode it received even when the collecting process
    is SIGKILLed, after the last ``meta/ndp_il.json`` update; the seeds of those episodes are
    read back from the data so that a resume continues after them.
    """
    recorded = len(meta["episode_seeds"])
    if recorded == total_episodes:
        return
    seeds = _episode_seeds_on_disk(root)
    if len(seeds) != total_episodes:
        raise NdpError(f"{root}: {len(seeds)} episodes in the data files but {total_episodes} "
                       f"in the metadata")
    meta["episode_seeds"] = seeds
    after_last = seeds[-1] - int(meta["seed"]) + 1 if seeds else 0
    # more on disk than recorded: continue after them; fewer (the record ran ahead of a
    # flush that never finished): redo the attempts after the last episode on disk
    meta["next_attempt"] = (max(int(meta["next_attempt"]), after_last)
                            if total_episodes > recorded else after_last)


def _read_meta(root: Path) -> dict:
    path = root / PROJECT_META
    if not path.is_file():
        raise NdpError(f"{root} was not written by `ndp-il collect` (no {PROJECT_META})")
    return json.loads(path.read_text())


def collect(task: str, out: str | Path, episodes: int, policy: Policy | None = None, *,
            seed: int = 0, video: bool = False, camera: str | None = None,
            only_success: bool = False, max_steps: int | None = None,
            stop_after_success: int | None = -1, flush_every: int = 10,
            max_attempts: int | None = None, resume: bool = False, overwrite: bool = False,
            progress: bool = True, policy_name: str = "",
            background_writer: bool = True) -> dict:
    """Roll out ``policy`` in ``task`` and write the episodes to a LeRobot dataset at ``out``.

    Args:
        task: a task name of :mod:`ndp_il.envs.registry`.
        out: dataset folder.
        episodes: number of episodes the dataset should hold.
        policy: observation -> action; the CLI passes a PPO expert's deterministic action.
        seed: base seed; attempt ``i`` resets with ``seed + i``.
        video: record a camera stream.
        camera: camera name for ``video`` (default: the env's default camera).
        only_success: keep successful episodes only.
        max_steps: cap on steps per episode (default: the task's length).
        stop_after_success: end an episode this many steps after its first success; ``-1``:
            10 for Meta-World tasks, off for Jaco (whose success is judged at the end).
        flush_every: episodes between flushes (1 = every episode survives even SIGKILL).
        max_attempts: give up after this many attempts (default ``20 * episodes``).
        resume: continue an existing collection at ``out`` up to ``episodes``.
        overwrite: replace an existing ``out``.
        progress: show a progress bar with the success rate.
        policy_name: recorded in ``meta/ndp_il.json``.
        background_writer: write in a worker process
            (:class:`~ndp_il.data.writer_process.BackgroundWriter`), overlapping writing
            with simulation, where the platform can fork; the files are the same.

    Returns:
        A summary: episodes written, attempts, success rate, frames, seconds, steps per second.
    """
    spec = task_spec(task)
    if episodes < 1:
        raise NdpError(f"--episodes must be at least 1, got {episodes}")
    if policy is None:
        raise NdpError("no policy given")
    out = Path(out)
    max_steps = max_steps or spec.max_steps
    if stop_after_success == -1:
        stop_after_success = 10 if spec.family == "metaworld" else None
    render_mode = "rgb_array" if video else None
    env_kwargs = {"camera_name": camera} if (video and camera and spec.family == "metaworld") \
        else {}
    env = make_env(task, seed=seed, render_mode=render_mode, **env_kwargs)

    if resume:
        if not out.exists():
            raise NdpError(f"cannot resume: {out} does not exist")
        meta = _read_meta(out)
        if meta.get("task") != task:
            raise NdpError(f"{out} holds task {meta.get('task')!r}, not {task!r}")
        writer = LeRobotWriter.open(out)
        camera_key = next((k for k in writer.features if k.startswith("observation.images.")),
                          None)
        if bool(camera_key) != video:
            raise NdpError(f"{out} was collected {'with' if camera_key else 'without'} video")
        camera = camera_key.removeprefix("observation.images.") if camera_key else None
        _reconcile_meta(out, meta, writer.meta.total_episodes)
    else:
        check_writable(out, overwrite)
        if out.exists():
            shutil.rmtree(out)
        camera = (camera or getattr(env, "camera_name", None) or "main") if video else None
        image_shape = None
        if video:
            env.reset(seed=seed)
            image_shape = env.render().shape
        meta = {"kind": "robot", "task": task, "description": spec.description, "seed": seed,
                "policy": policy_name, "only_success": only_success, "max_steps": max_steps,
                "stop_after_success": stop_after_success, "next_attempt": 0,
                "episode_seeds": [], "attempts_succeeded": 0}
        writer = LeRobotWriter.create(out, fps=int(spec.control_hz),
                                      features=robot_features(spec.obs_dim, spec.act_dim, camera,
                                                              image_shape),
                                      robot_type=spec.family, repo_id=f"local/{out.name}")
        writer.flush()
        (out / PROJECT_META).write_text(json.dumps(meta, indent=2))

    done = writer.meta.total_episodes
    sink: LeRobotWriter | BackgroundWriter = writer
    if background_writer and fork_available():
        sink = BackgroundWriter(writer)
    attempt = int(meta["next_attempt"])
    max_attempts = max_attempts or 20 * episodes
    began, frames, successes, attempts_now = time.perf_counter(), 0, 0, 0
    bar = tqdm(total=episodes, initial=done, desc=f"collect {task}", unit="episode",
               disable=not progress)
    pending = 0

    def write_meta() -> None:
        meta["next_attempt"] = attempt
        replace_text(out / PROJECT_META, json.dumps(meta, indent=2))

    previous_handler = signal.getsignal(signal.SIGTERM)

    def on_sigterm(signum, frame):  # a kill stops like Ctrl-C: the finally below flushes
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_sigterm)
    try:
        while done < episodes:
            if attempt >= max_attempts:
                raise NdpError(f"gave up after {attempt} attempts: {done} of {episodes} "
                               f"episodes collected (success rate too low for --only-success)")
            episode = rollout_episode(env, policy, seed + attempt, max_steps=max_steps,
                                      stop_after_success=stop_after_success, render=video,
                                      success_at_any_step=spec.family == "metaworld")
            attempt += 1
            attempts_now += 1
            successes += episode.success
            meta["attempts_succeeded"] = int(meta.get("attempts_succeeded", 0)) + episode.success
            if only_success and not episode.success:
                continue
            sink.add_episode(episode.frames(camera), spec.description)
            meta["episode_seeds"].append(episode.seed)
            frames += len(episode.actions)
            done += 1
            pending += 1
            if pending >= flush_every:
                if isinstance(sink, BackgroundWriter):
                    sink.flush(wait=False)  # queued: the worker flushes in order
                else:
                    sink.flush()
                write_meta()
                pending = 0
            bar.update(1)
            bar.set_postfix(success=f"{successes / attempts_now:.2f}")
    finally:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous_handler)
        bar.close()
        try:
            sink.finalize()
            write_meta()
        finally:
            env.close()
        if done == 0 and not resume:  # nothing collected: leave no empty dataset behind
            shutil.rmtree(out, ignore_errors=True)
    seconds = time.perf_counter() - began
    return {"task": task, "episodes": done, "attempts": attempts_now,
            "success_rate": successes / max(attempts_now, 1), "frames": frames,
            "seconds": seconds, "steps_per_s": frames / seconds if seconds else 0.0}
