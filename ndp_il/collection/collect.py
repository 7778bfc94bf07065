"""Collect demonstrations from a policy (the PPO experts) into a LeRobot v3.0 dataset.

Notation: observation ``s`` (float32, the task's ``obs_dim``), action ``a`` (``act_dim``),
reward ``r``, success flag; an episode ``i`` is reset with seed ``seed + i`` (``i`` counts
attempts, failed ones included, so a resumed collection reproduces an uninterrupted one).

Per frame, LeRobot's convention: ``observation.state`` = the robot's own entries of ``s_t``
(``TaskSpec.robot_index``), ``observation.environment_state`` = its object and goal entries
(``TaskSpec.environment_index``), both with ``names``; ``action`` = ``a_t``, ``next.reward`` =
``r_t``, ``next.success`` = success after the step, ``next.done`` = last frame of the episode,
``episode_seed``, ``sim_state`` = the MuJoCo state ``[qpos, qvel]`` at ``s_t``
(:mod:`ndp_il.envs.sim_state`; robomimic's ``states`` on export); with ``video`` also
``observation.images.<camera>`` (an (H, W, 3) uint8 image stream), stored as
``image_format``: ``"video"`` (the default) a LeRobot ``video`` feature (AV1 MP4 files, lossy,
what LeRobot's trainers read fastest), ``"png"`` an ``image`` feature (lossless PNG frames in
the parquet files). The task string is the task's description.

Interrupt safety: the dataset is flushed (parquet files closed, ``info.json``/``stats.json``
written) after every ``flush_every`` episodes and whenever the collection stops: Ctrl-C
(SIGINT) or a kill (SIGTERM, turned into the same clean stop) leaves a loadable dataset holding
every completed episode; ``resume`` continues to the requested count. With the background
writer (:mod:`ndp_il.data.writer_process`; by default for collections of 5,000 steps or
more, or when this process runs children already) the
periodic flushes are queued, not waited for (the worker performs them in order), and even a
SIGKILL of the collecting process loses no completed episode: the worker flushes what it was
sent when its pipe closes. ``resume`` reconciles ``meta/ndp_il.json`` with the data (the
seeds of episodes written after its last update are read back from the data files). In
process (``background_writer=False``), a SIGKILL can lose the (at most ``flush_every - 1``)
episodes since the last flush; ``resume`` drops the file such a kill leaves unfinished.

Write failures (a full disk, any ``OSError`` of the writer, in process or in the worker): the
dataset is rolled back to its last successful flush
(:meth:`~ndp_il.data.writer.LeRobotWriter.rollback`), ``meta/ndp_il.json`` is brought in line
with the episodes kept (the attempts whose episodes were lost are made again by ``resume``),
and the one-line :class:`~ndp_il.core.errors.NdpError` says why and how many episodes were kept; a
new collection that kept none is removed. ``resume`` refuses a dataset that does not pass
:func:`~ndp_il.data.validate.validate_dataset` (naming the first problem), one with no
episodes, and options that contradict the recorded ones.

``meta/ndp_il.json`` records the task, the options (seed, only_success, max_steps,
stop_after_success, camera, image_format), the episodes asked for, the next attempt index, the
successful attempts and every episode's seed; ``seed`` is always the seed of attempt 0.

Parallel episodes (``workers``): the episodes are rolled out by the one episode runner
(:func:`ndp_il.envs.runner.record_episodes`), in this process (``workers=1``, in the env made
here) or in ``W`` worker processes, and come back in attempt order; the loop below, the one
writer and the record are the same for any ``W``. An episode depends only on its seed (its
env is reset with it, the policy is reset, torch runs one thread in every process), so the
dataset is the same, byte for byte, for any ``W``. Without ``only_success`` exactly the
missing attempts are asked for; with it the workers run at most ``2 W`` attempts ahead, and
those past the last episode kept are dropped. Workers end with the collection (Ctrl-C,
SIGTERM, a write failure, or SIGKILL of the collecting process), so stopping and ``resume``
work as with one process.

Shards (``shard="I/N"``, :mod:`ndp_il.collection.shards`): ``episodes`` is the total over the
``N`` shards; shard ``I`` collects its share in its own, disjoint seed block (recorded in
``meta/ndp_il.json`` ``shard``; ``seed`` is then the block's first seed, the base seed is
``shard.base_seed``), gives up at the block's end, and resumes inside it.
:func:`ndp_il.data.merge.merge_datasets` joins the shards.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ndp_il.collection.shards import (
    ATTEMPTS_PER_EPISODE,
    Shard,
    ShardPlan,
    parse_shard,
    plan_shard,
    recorded_plan,
)
from ndp_il.collection.sources import ExpertSource, NoisySource
from ndp_il.core.atomic import (
    FOLDER,
    atomic_output,
    check_output,
    describe_write_failure,
    lock_output,
    replace_text,
)
from ndp_il.core.children import start_fork_server, worth_children
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.core.progress import progress_bar
from ndp_il.core.signals import signals_deferred, sigterm_as_ctrl_c
from ndp_il.data.reader import INFO_FILE, read_columns, read_layout, vector_frames
from ndp_il.data.robot_dataset import EXECUTED_KEY
from ndp_il.data.validate import validate_dataset
from ndp_il.data.writer import (
    DatasetWriteError,
    LeRobotWriter,
    drop_unfinished_files,
)
from ndp_il.data.writer_process import BackgroundWriter
from ndp_il.envs.observation_layout import CAMERA_PREFIX, ENVIRONMENT_KEY, ObservationLayout
from ndp_il.envs.registry import TaskSpec, make_camera_env, make_env, task_spec
from ndp_il.envs.rollout import ActFn, Episode
from ndp_il.envs.runner import (
    LoadedPolicy,
    PolicySource,
    Recording,
    RunOptions,
    recorded_episodes,
)
from ndp_il.envs.sim_state import sim_state_names

PROJECT_META = "meta/ndp_il.json"
DEFAULT_EPISODES = 100
IMAGE_FORMATS = {"video": "video", "png": "image"}  # --image-format -> the feature's dtype
MAX_ACTION_NOISE = 1.0
"""The largest DART noise scale: the half-width of the action range ``[-1, 1]``."""


def robot_features(spec: TaskSpec, sim_names: list[str] | None = None,
                   camera: str | None = None,
                   image_shape: tuple[int, int, int] | None = None,
                   image_format: str = "video") -> dict[str, dict]:
    """LeRobot features of a collected robot dataset of task ``spec``.

    ``s`` is split as LeRobot's policies expect it: ``observation.state`` holds the robot's
    own entries (``spec.robot_index``: proprioception, targets, the episode time) and
    ``observation.environment_state`` the objects and goals (``spec.environment_index``), each
    with a name per entry.

    Args:
        spec: the task.
        sim_names: the MuJoCo state's entry names: adds ``sim_state`` (None: no such feature).
        camera: the camera of the image stream (None: no stream).
        image_shape: the stream's ``(H, W, 3)``.
        image_format: ``"video"`` (a ``video`` feature) or ``"png"`` (an ``image`` feature).
    """
    stored = ObservationLayout.of_task(spec).names(spec.observation_names)
    features = {key: {"dtype": "float32", "shape": (len(names),), "names": names}
                for key, names in stored.items()}
    features.update({
        "action": {"dtype": "float32", "shape": (spec.act_dim,),
                   "names": list(spec.action_names)},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "episode_seed": {"dtype": "int64", "shape": (1,), "names": None},
    })
    if sim_names is not None:
        features["sim_state"] = {"dtype": "float64", "shape": (len(sim_names),),
                                 "names": list(sim_names)}
    if camera is not None:
        features[f"{CAMERA_PREFIX}{camera}"] = {
            "dtype": IMAGE_FORMATS[image_format], "shape": tuple(image_shape),
            "names": ["height", "width", "channels"]}
    return features


def _recorded_image_format(features: dict, camera_key: str | None) -> str | None:
    """The ``--image-format`` a dataset's camera stream was collected with (None: no stream)."""
    if camera_key is None:
        return None
    dtype = features[camera_key].get("dtype")
    return next((name for name, d in IMAGE_FORMATS.items() if d == dtype), str(dtype))


def _check_image_format(image_format: str | None, video: bool) -> None:
    if image_format is not None and image_format not in IMAGE_FORMATS:
        raise OptionError(f"{param('image_format')} must be one of {', '.join(IMAGE_FORMATS)}, "
                          f"got "
                       f"{image_format!r}")
    if image_format is not None and not video:
        raise OptionError(f"{param('image_format')} {image_format} needs {param('video', True)}")


def episode_frames(episode: Episode, spec: TaskSpec, features: dict[str, dict],
                   camera: str | None) -> dict[str, np.ndarray]:
    """The arrays of one episode for :meth:`LeRobotWriter.add_episode`.

    ``features`` are the dataset's: a dataset collected before ``s`` was split (one
    ``observation.state`` of ``obs_dim`` entries, no ``sim_state``) is continued in its layout.
    """
    n = len(episode.actions)
    done = np.zeros((n, 1), dtype=bool)
    done[-1] = True
    states = np.asarray(episode.states, dtype=np.float32)
    frames = ObservationLayout.of_task(spec, split=ENVIRONMENT_KEY in features).split(states)
    frames.update({
        "action": np.asarray(episode.actions, dtype=np.float32),
        "next.reward": np.asarray(episode.rewards, dtype=np.float32)[:, None],
        "next.success": np.asarray(episode.successes, dtype=bool)[:, None],
        "next.done": done,
        "episode_seed": np.full((n, 1), episode.seed, dtype=np.int64),
    })
    if "sim_state" in features:
        frames["sim_state"] = np.asarray(episode.sim_states, dtype=np.float64)
    if camera is not None:
        frames[f"observation.images.{camera}"] = np.asarray(episode.images, dtype=np.uint8)
    return frames


def _episodes_on_disk(root: Path, at_any_step: bool) -> tuple[list[int], list[bool]]:
    """The ``episode_seed`` and success of every episode in the data files, by episode index.

    Success is :meth:`TaskSpec.episode_success` on whole columns (``at_any_step``: the task's
    rule).
    """
    layout = read_layout(root)
    columns = read_columns(layout, ["episode_index", "episode_seed", "next.success"])
    episode = columns["episode_index"].to_numpy()
    seed = vector_frames(columns["episode_seed"], "int64").reshape(-1)
    success = vector_frames(columns["next.success"], "bool").reshape(-1)
    if not len(episode):
        return [], []
    first = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])  # frames are in order
    last = np.r_[first[1:], len(episode)] - 1
    judged = np.logical_or.reduceat(success, first) if at_any_step else success[last]
    return [int(s) for s in seed[first]], [bool(s) for s in judged]


def _reconcile_meta(root: Path, meta: dict, total_episodes: int, *, rewind: bool = False) -> None:
    """Bring ``meta/ndp_il.json``'s bookkeeping up to the episodes actually on disk.

    The background writer flushes every episode it received even when the collecting process
    is SIGKILLed, after the last ``meta/ndp_il.json`` update; the seeds of those episodes are
    read back from the data so that a resume continues after them. With ``rewind`` (after a
    failed write, rolled back) the next attempt is the one after the last episode kept, so
    that the attempts whose episodes were lost are made again.
    """
    recorded = len(meta["episode_seeds"])
    if recorded == total_episodes and not rewind:
        return
    any_step = task_spec(meta["task"]).success_at_any_step
    seeds, successes = _episodes_on_disk(root, any_step) if total_episodes else ([], [])
    if len(seeds) != total_episodes:
        raise OptionError(f"{root}: {len(seeds)} episodes in the data files but {total_episodes} "
                       f"in the metadata")
    meta["episode_seeds"] = seeds
    after_last = seeds[-1] - int(meta["seed"]) + 1 if seeds else 0
    # more on disk than recorded: continue after them; fewer (the record ran ahead of a
    # flush that never finished): redo the attempts after the last episode on disk
    meta["next_attempt"] = (max(int(meta["next_attempt"]), after_last)
                            if total_episodes > recorded and not rewind else after_last)
    # every attempt is kept without --only-success; with it, the attempts not kept failed
    meta["attempts_succeeded"] = int(sum(successes))


def _read_meta(root: Path) -> dict:
    path = root / PROJECT_META
    if not path.is_file():
        raise OptionError(f"{root} was not written by `ndp-il collect` (no {PROJECT_META})")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise OptionError(f"{path} is not valid JSON: {err}") from None
    missing = [k for k in ("task", "seed", "next_attempt", "episode_seeds") if k not in meta]
    if not isinstance(meta, dict) or missing:
        raise OptionError(f"{path} lacks {missing}: not written by `ndp-il collect`")
    return meta


def _check_resumable(out: Path) -> None:
    """Refuse (one line) a dataset that cannot be continued: empty or not valid."""
    try:
        total = json.loads((out / INFO_FILE).read_text()).get("total_episodes")
    except (OSError, ValueError, AttributeError):
        total = None
    if total == 0:
        raise OptionError(f"cannot resume: {out} holds no episodes yet; start again with "
                          f"{param('overwrite', True)}")
    problems = validate_dataset(out)
    if problems:
        raise NdpError(f"cannot resume: {out} is not a valid dataset ({problems[0]})")


def _show(value: object) -> str:
    if value is None or isinstance(value, bool):
        return {None: "off", True: "on", False: "off"}[value]
    return str(value)


def _settle(given: dict[str, object], meta: dict) -> dict[str, object]:
    """The options of a resumed collection: given ones must equal the recorded ones.

    Args:
        given: option name -> value, None where not given.
        meta: the recorded ``meta/ndp_il.json``.

    Returns:
        The options with the recorded value where none was given.
    """
    settled = {}
    for key, value in given.items():
        if key not in meta:  # recorded by a later version only: take what is given
            settled[key] = value
        elif value is None or value == meta[key]:
            settled[key] = meta[key]
        else:
            raise OptionError(f"{param(key)} {_show(value)} contradicts the "
                              f"collection being resumed ({key} {_show(meta[key])})")
    return settled


def _check_options(spec, seed: int | None, max_steps: int | None,
                   stop_after_success: int | None) -> None:
    if seed is not None and seed < 0:
        raise OptionError(f"{param('seed')} must be >= 0, got {seed}")
    if max_steps is not None and not 1 <= max_steps <= spec.max_steps:
        raise OptionError(f"{param('max_steps')} must be between 1 and {spec.max_steps} (the "
                          f"episode "
                       f"length of {spec.name}), got {max_steps}")
    if stop_after_success is not None and stop_after_success < -1:
        raise OptionError(f"{param('stop_after_success')} must be >= 0 (or -1 for the default), "
                          f"got "
                       f"{stop_after_success}")


def _failure_message(reason: str, kept: int, out: Path, removed: bool,
                     rollback_problem: str | None, replacing: Path | None = None) -> str:
    if replacing is not None:
        return f"writing the dataset failed ({reason}); the existing {replacing} is kept"
    if removed:
        message = f"writing the dataset failed ({reason}); 0 episodes kept, {out} removed"
    else:
        noun = "episode" if kept == 1 else "episodes"
        message = (f"writing the dataset failed ({reason}); {kept} {noun} kept in {out}, "
                   f"continue with {param('resume', True)}")
    if rollback_problem:
        message += (f" (rolling back failed too: {rollback_problem}; check it with "
                    f"`ndp-il dataset validate {out}`)")
    return message


def collect(task: str, out: str | Path, episodes: int | None,
            policy: ActFn | PolicySource | None = None, *,
            seed: int | None = None, video: bool | None = None, camera: str | None = None,
            image_format: str | None = None, only_success: bool | None = None,
            max_steps: int | None = None,
            stop_after_success: int | None = None, flush_every: int = 10,
            max_attempts: int | None = None, resume: bool = False, overwrite: bool = False,
            progress: bool = True, policy_name: str = "",
            background_writer: bool | None = None, workers: int = 1,
            shard: Shard | str | None = None,
            action_noise: float | Sequence[float] | None = None) -> dict:
    """Roll out ``policy`` in ``task`` and write the episodes to a LeRobot dataset at ``out``.

    ``seed``, ``only_success``, ``max_steps``, ``stop_after_success``, ``video``, ``camera``
    and ``image_format`` default to None, "not given": a new collection then uses the
    defaults below, a resumed one the values recorded in ``meta/ndp_il.json`` (the stream and
    its image format: the dataset's camera feature and its dtype); a given value that differs
    from the recorded one is refused (the resumed dataset would mix two collections).

    Args:
        task: a task name of :mod:`ndp_il.envs.registry`.
        out: dataset folder.
        episodes: number of episodes the dataset should hold (with ``shard``: all shards
            together); None: 100, or on a resume the number recorded.
        policy: observation -> action (run in this process, or copied to workers), or a
            :class:`~ndp_il.envs.runner.PolicySource` built in every process (the CLI passes
            :class:`~ndp_il.collection.sources.ExpertSource`, a PPO expert's deterministic
            action).
        seed: base seed (>= 0, default 0); attempt ``i`` resets with ``seed + i`` (with
            ``shard``: ``seed`` + the shard's offset + ``i``).
        video: record a camera stream (None: no stream, or on a resume the recorded one).
        camera: camera name for ``video``, one of the env's cameras (default: the env's
            default camera: ``corner`` for Meta-World, ``side`` for Pick, ``wide`` for Throw).
        image_format: how ``video`` stores the frames: ``"video"`` (default; MP4 files, a
            LeRobot ``video`` feature) or ``"png"`` (PNG frames in the parquet files, an
            ``image`` feature).
        only_success: keep successful episodes only (default False).
        max_steps: cap on steps per episode, 1 to the task's length (the default).
        stop_after_success: end an episode this many steps after its first success; None or
            ``-1``: 10 for Meta-World tasks, off for Jaco (whose success is judged at the end).
        flush_every: episodes between flushes (1 = every episode survives even SIGKILL).
        max_attempts: give up after this many attempts (default ``20 * episodes``).
        resume: continue an existing collection at ``out`` up to ``episodes``; the dataset
            must validate (:func:`~ndp_il.data.validate.validate_dataset`) after the files of
            an unfinished write are dropped.
        overwrite: replace an existing ``out`` (not with ``resume``): the new dataset is
            collected in a temporary folder beside it and swapped in once complete; when the
            collection gives up, fails, is interrupted or killed, ``out`` stays as it was.
        progress: show a progress bar with the success rate.
        policy_name: recorded in ``meta/ndp_il.json``.
        action_noise: DART's noise (Laskey et al. 2017): execute ``clip(a + S n, -1, 1)``
            with ``n ~ N(0, I)`` per step (a generator seeded by the episode's reset seed), one
            ``S`` for every action entry or one per entry, in the action's units; ``action``
            records the clean ``a`` (the policy's label of the visited state) and
            ``executed_action`` what was executed. None: as recorded on a resume, else 0 (no
            noise). ``policy`` must be an :class:`~ndp_il.collection.sources.ExpertSource` or
            a function of ``s`` alone (its clean action of each step is the label).
        background_writer: write in a worker process
            (:class:`~ndp_il.data.writer_process.BackgroundWriter`), overlapping writing
            with simulation; the files are the same. None: where it pays for the worker's
            start (:func:`~ndp_il.core.children.worth_children`: the fork server runs
            already, or the collection has at least 5,000 steps).
        workers: processes rolling out episodes (the dataset is the same for any number);
            each gets the policy by value (a ``PolicySource`` should be a light description).
        shard: ``"I/N"``: collect shard ``I`` of ``N`` of the ``episodes`` (its own seed
            block, :mod:`ndp_il.collection.shards`); a resume keeps the recorded one.

    Returns:
        A summary of the whole dataset: ``episodes``, ``frames``, ``attempts`` (all attempts
        recorded, failed ones included) and ``success_rate`` (over those attempts); of this
        run: ``new_episodes``, ``new_frames``, ``new_attempts``, ``new_success_rate``,
        ``seconds`` and ``steps_per_s`` (kept frames per second); and ``task``.

    Raises:
        NdpError: A bad or contradictory option, a dataset that cannot be resumed, or a failed
            write (a full disk, say): the dataset then holds the episodes of its last
            successful flush (``meta/ndp_il.json`` agrees, so ``resume`` continues), and the
            one-line message says why and how many episodes were kept. Also when another
            process writes ``out``: ``out`` is locked
            (:func:`~ndp_il.core.atomic.lock_output`) for the whole collection, by the
            background writer too until it has written everything.
    """
    out = Path(out)
    options = dict(seed=seed, video=video, camera=camera, image_format=image_format,
                   only_success=only_success, max_steps=max_steps,
                   stop_after_success=stop_after_success, flush_every=flush_every,
                   max_attempts=max_attempts, progress=progress, policy_name=policy_name,
                   background_writer=background_writer, workers=workers, shard=shard,
                   action_noise=action_noise)
    with lock_output(out, reentrant=True):  # taken by `ndp-il collect` already
        if resume or not overwrite or not out.exists() or _is_empty(out):
            return _collect(task, out, episodes, policy, resume=resume, overwrite=overwrite,
                            **options)
        task_spec(task)
        try:  # atomic_output checks the output before anything is collected
            with atomic_output(out, overwrite=True, kind=FOLDER) as tmp:
                return _collect(task, tmp, episodes, policy, replacing=out, **options)
        except KeyboardInterrupt:
            raise KeyboardInterrupt(f"the new collection was discarded; {out} is kept as it "
                                    f"was") from None


def _is_empty(folder: Path) -> bool:
    return folder.is_dir() and not any(folder.iterdir())


@dataclass(frozen=True)
class CollectionPlan:
    """A checked collection request: what :func:`collect` will do, before anything is written.

    Built by :func:`plan_collection` from the options and, on a resume, the recorded ones
    (a given option that contradicts the record is refused there); :func:`collect` then
    opens or creates the dataset and runs the loop over it.

    Attributes:
        spec: The task.
        out: The folder written (a temporary one beside ``replacing`` for ``--overwrite``).
        replacing: The dataset ``out`` will replace, or None.
        resume: Whether an existing collection is continued.
        source: The policy as a runner source (DART's noisy one where ``noise`` is set).
        noise: DART's scales per action entry, or None.
        seed: The seed of attempt 0 (a shard: the first of its block).
        episodes: The episodes the dataset should hold.
        only_success: Keep successful episodes only.
        max_steps: The cap on steps per episode.
        stop_after_success: Steps run after the first success (None: to the end).
        video: Whether a camera stream is recorded.
        camera: The camera asked for (a resume: the recorded one; None: the env's default).
        image_format: The stream's format (None: no stream, or the default).
        shard: The shard's seed block, or None.
        max_attempts: The attempts the dataset may have made in all.
        flush_every: Episodes between flushes.
        workers: Processes rolling out episodes.
        background_writer: Whether a worker process writes.
        progress: Show a progress bar.
        policy_name: Recorded in ``meta/ndp_il.json``.
        recorded: A resume's ``meta/ndp_il.json`` (None: a new collection).
    """

    spec: TaskSpec
    out: Path
    replacing: Path | None
    resume: bool
    source: Any
    noise: tuple[float, ...] | None
    seed: int
    episodes: int
    only_success: bool
    max_steps: int
    stop_after_success: int | None
    video: bool
    camera: str | None
    image_format: str | None
    shard: ShardPlan | None
    max_attempts: int
    flush_every: int
    workers: int
    background_writer: bool
    progress: bool
    policy_name: str
    recorded: dict | None = None


@dataclass
class _Setup:
    """The opened collection: its writer, env, features and record (``meta/ndp_il.json``).

    ``camera`` is the camera rendered (None: no stream), ``image_name`` its feature's name.
    """

    writer: LeRobotWriter
    env: Any
    features: dict[str, dict]
    meta: dict
    image_name: str | None
    camera: str | None


def _settle_shard(meta: dict, shard: Shard | str | None, episodes: int | None,
                  given: dict) -> ShardPlan | None:
    """A resumed collection's shard: given ``shard``, ``episodes`` and seed must match it.

    Returns:
        The recorded plan (None: not a shard); ``given["seed"]`` is then settled here.
    """
    record = meta.get("shard")
    if record is None:
        if shard is not None:
            raise OptionError(f"{param('shard')} {shard} contradicts the collection being resumed "
                              f"(not a "
                           f"shard)")
        return None
    plan = recorded_plan(record)
    if shard is not None and parse_shard(shard) != plan.shard:
        raise OptionError(f"{param('shard')} {shard} contradicts the collection being resumed "
                          f"(shard "
                       f"{plan.shard})")
    if episodes is not None and episodes != plan.total_episodes:
        raise OptionError(f"{param('episodes')} {episodes} contradicts the shard being resumed "
                          f"(episodes "
                       f"{plan.total_episodes} over all shards: its seed block depends on it)")
    if given["seed"] is not None and given["seed"] != plan.base_seed:
        raise OptionError(f"{param('seed')} {given['seed']} contradicts the collection being "
                          f"resumed "
                       f"(seed {plan.base_seed})")
    given["seed"] = None  # meta's seed is the block's first seed
    return plan


def plan_collection(task: str, out: str | Path, episodes: int | None,
                    policy: ActFn | PolicySource | None, *, seed: int | None = None,
                    video: bool | None = None, camera: str | None = None,
                    image_format: str | None = None, only_success: bool | None = None,
                    max_steps: int | None = None, stop_after_success: int | None = None,
                    flush_every: int = 10, max_attempts: int | None = None,
                    progress: bool = True, policy_name: str = "",
                    background_writer: bool | None = None, workers: int = 1,
                    shard: Shard | str | None = None,
                    action_noise: float | Sequence[float] | None = None,
                    resume: bool = False, overwrite: bool = False,
                    replacing: Path | None = None) -> CollectionPlan:
    """Every check of a :func:`collect` request, and the plan it gives; nothing is written.

    The arguments are :func:`collect`'s (``replacing``: the dataset ``out`` will replace). A
    resume reads ``out``'s record and features (read only) and settles the options against
    them.

    Raises:
        NdpError: The first bad or contradictory option, in one line.
    """
    spec = task_spec(task)
    out = Path(out)
    _check_request(spec, episodes, policy, seed, video, camera, image_format, max_steps,
                   stop_after_success, resume, overwrite, workers, shard)
    source = _policy_source(task, policy, workers, video)
    if stop_after_success == -1:
        stop_after_success = None
    given = {"seed": seed, "only_success": only_success, "max_steps": max_steps,
             "stop_after_success": stop_after_success,
             "action_noise": check_action_noise(action_noise, spec.act_dim)}
    recorded = None
    if resume:
        recorded, settled, plan, video, camera, image_format = _resumed_request(
            task, out, video, camera, image_format, given, episodes, shard)
        seed = int(settled["seed"])
        only_success = bool(settled["only_success"])
        max_steps = int(settled["max_steps"] or spec.max_steps)
        stop_after_success = settled["stop_after_success"]
        noise = recorded.get("action_noise") or None
        target = (plan.episodes if plan is not None else episodes if episodes is not None
                  else int(recorded.get("episodes", DEFAULT_EPISODES)))
    else:
        seed = 0 if seed is None else seed
        only_success = bool(only_success)
        target = DEFAULT_EPISODES if episodes is None else episodes
        plan = None if shard is None else plan_shard(parse_shard(shard), target, seed,
                                                     only_success)
        max_steps = max_steps or spec.max_steps
        if stop_after_success is None:
            stop_after_success = spec.stop_after_success
        noise = given["action_noise"] or None
        video = bool(video)
        if video:
            image_format = image_format or "video"
        check_output(out, overwrite=overwrite, kind=FOLDER)
        if plan is not None:  # attempt 0: the first seed of the shard's block
            seed, target = plan.first_seed, plan.episodes
    if noise:  # DART: the runner executes noisy actions, the clean ones are the labels
        _check_labeller(source)
        source = NoisySource(source, tuple(noise))
    if plan is not None:  # a shard: its seed block bounds the attempts
        if max_attempts is not None and max_attempts > plan.max_attempts:
            raise NdpError(f"max_attempts {max_attempts} runs past the shard's seed block "
                           f"({plan.max_attempts} attempts)")
        max_attempts = max_attempts or plan.max_attempts
    if background_writer is None:  # where writing in a second process pays for its start
        background_writer = worth_children(target * max_steps)
    return CollectionPlan(
        spec=spec, out=out, replacing=replacing, resume=resume, source=source,
        noise=None if not noise else tuple(noise), seed=seed, episodes=target,
        only_success=only_success, max_steps=max_steps, stop_after_success=stop_after_success,
        video=bool(video), camera=camera, image_format=image_format, shard=plan,
        max_attempts=max_attempts or ATTEMPTS_PER_EPISODE * target, flush_every=flush_every,
        workers=workers, background_writer=bool(background_writer), progress=progress,
        policy_name=policy_name, recorded=recorded)


def _resumed_request(task: str, out: Path, video: bool | None, camera: str | None,
                     image_format: str | None, given: dict, episodes: int | None,
                     shard: Shard | str | None):
    """A resume's record, settled options, shard, stream, camera and format (read only)."""
    if not out.exists():
        raise NdpError(f"cannot resume: {out} does not exist")
    merged = _merged_record(out)
    if merged is not None:
        raise NdpError(f"cannot resume: {out} is a merge of {len(merged)} datasets (`ndp-il "
                       f"dataset merge`); resume a shard and merge again")
    meta = _read_meta(out)
    if meta.get("task") != task:
        raise OptionError(f"{out} holds task {meta.get('task')!r}, not {task!r}")
    plan = _settle_shard(meta, shard, episodes, given)
    if given.get("action_noise") and "action_noise" not in meta:
        raise OptionError(f"{param('action_noise')} contradicts the collection being resumed "
                          f"({out} was "
                       f"collected without action noise)")
    settled = _settle(given, meta)
    try:
        features = read_layout(out).features
    except NdpError:
        _check_resumable(out)  # what is wrong, in a resume's words
        raise
    camera_key = next((k for k in features if k.startswith(CAMERA_PREFIX)), None)
    if video is not None and bool(camera_key) != video:
        given_text = param("video", True) if video else param("video", False)
        raise OptionError(f"{given_text} contradicts the collection being resumed: {out} was "
                       f"collected {'with' if camera_key else 'without'} video; resume it "
                       f"without {given_text} (it keeps its own)")
    if camera_key is None and (camera is not None or image_format is not None):
        named = param("camera") if camera is not None else param("image_format")
        raise OptionError(f"{named} contradicts the collection being resumed: {out} was "
                       f"collected without video")
    image_name = camera_key.removeprefix(CAMERA_PREFIX) if camera_key else None
    recorded_camera = meta.get("camera", image_name)
    if camera is not None and camera != recorded_camera:
        raise OptionError(f"{param('camera')} {camera} contradicts the collection being resumed "
                       f"(camera {recorded_camera})")
    recorded_format = _recorded_image_format(features, camera_key)
    if image_format is not None and image_format != recorded_format:
        raise OptionError(f"{param('image_format')} {image_format} contradicts the collection "
                          f"being "
                       f"resumed (image_format {recorded_format})")
    return meta, settled, plan, camera_key is not None, recorded_camera, recorded_format


def _reopen(plan: CollectionPlan) -> _Setup:
    """Open a planned resume: unfinished files dropped, the dataset valid, the record true."""
    out, meta = plan.out, dict(plan.recorded)
    drop_unfinished_files(out)
    _check_resumable(out)
    features = read_layout(out).features
    camera_key = next((k for k in features if k.startswith(CAMERA_PREFIX)), None)
    writer = LeRobotWriter.open(out)
    _reconcile_meta(out, meta, writer.meta.total_episodes)
    if plan.video:
        env, camera = make_camera_env(plan.spec.name, plan.seed, plan.camera,
                                      legacy="camera" not in meta)
    else:
        env, camera = make_env(plan.spec.name, seed=plan.seed), None
    meta.setdefault("camera", camera)
    meta.setdefault("image_format", plan.image_format)
    meta["episodes"] = plan.episodes
    image_name = camera_key.removeprefix(CAMERA_PREFIX) if camera_key else None
    return _Setup(writer, env, features, meta, image_name, camera if plan.video else None)


def _merged_record(root: Path) -> list | None:
    """The ``merge`` list of a merged dataset's ``meta/ndp_il.json`` (None: not a merge)."""
    try:
        merged = json.loads((root / PROJECT_META).read_text()).get("merge")
    except (OSError, ValueError, AttributeError):
        return None
    return merged.get("sources", []) if isinstance(merged, dict) else None


def _create_new(plan: CollectionPlan) -> _Setup:
    """Create a planned collection's empty dataset, its features and its record."""
    spec, out = plan.spec, plan.out
    task = spec.name
    if plan.video:
        env, camera = make_camera_env(task, plan.seed, plan.camera)
        env.reset(seed=plan.seed)
        image_shape = env.render().shape
    else:
        env, camera, image_shape = make_env(task, seed=plan.seed), None, None
    features = robot_features(spec, sim_state_names(env), camera, image_shape,
                              plan.image_format or "video")
    if plan.noise:
        features[EXECUTED_KEY] = {"dtype": "float32", "shape": (spec.act_dim,),
                                  "names": list(spec.action_names)}
    meta = {"kind": "robot", "task": task, "description": spec.description, "seed": plan.seed,
            "policy": plan.policy_name, "only_success": plan.only_success,
            "max_steps": plan.max_steps, "stop_after_success": plan.stop_after_success,
            "camera": camera, "image_format": plan.image_format, "episodes": plan.episodes,
            "next_attempt": 0, "episode_seeds": [], "attempts_succeeded": 0,
            "action_noise": None if plan.noise is None else list(plan.noise)}
    if plan.shard is not None:
        meta["shard"] = plan.shard.record()
    try:
        if out.exists():  # an empty folder (a non-empty one is replaced by collect())
            out.rmdir()
        writer = LeRobotWriter.create(out, fps=int(spec.control_hz), features=features,
                                      robot_type=spec.family, repo_id=f"local/{out.name}")
        writer.flush()
        replace_text(out / PROJECT_META, json.dumps(meta, indent=2))
    except (OSError, DatasetWriteError) as err:
        env.close()
        shutil.rmtree(out, ignore_errors=True)
        reason = (err.reason if isinstance(err, DatasetWriteError)
                  else describe_write_failure(err))
        raise OptionError(_failure_message(reason, 0, out, True, None, plan.replacing)) from None
    except BaseException:  # Ctrl-C or a kill while the dataset is made: none is left
        env.close()
        shutil.rmtree(out, ignore_errors=True)
        raise
    return _Setup(writer, env, features, meta, camera, camera)


def _policy_source(task: str, policy: ActFn | PolicySource | None, workers: int,
                   video: bool) -> PolicySource:
    """``policy`` as a source the runner builds in each process; refuse what cannot run."""
    if policy is None:
        raise NdpError("no policy given")
    if hasattr(policy, "build") and hasattr(policy, "task"):
        if policy.task != task:
            raise NdpError(f"the policy acts in task {policy.task!r}, not {task!r}")
        return policy
    return LoadedPolicy(task, policy)


def _collect(task: str, out: Path, episodes: int | None, policy: ActFn | PolicySource | None,
             **options) -> dict:
    """:func:`collect` into ``out``: plan (every check), open or create, run."""
    plan = plan_collection(task, out, episodes, policy, **options)
    if plan.background_writer or plan.workers > 1:  # its imports overlap the set-up below
        start_fork_server()
    setup = _reopen(plan) if plan.resume else _create_new(plan)
    return _run(plan, setup)


def _run(plan: CollectionPlan, setup: _Setup) -> dict:
    """The collection loop of an opened plan: episodes in seed order, flushed, recorded."""
    spec, out, replacing, resume = plan.spec, plan.out, plan.replacing, plan.resume
    task, episodes, seed, only_success = spec.name, plan.episodes, plan.seed, plan.only_success
    writer, env, features, meta = setup.writer, setup.env, setup.features, setup.meta
    image_name, noise, flush_every = setup.image_name, plan.noise, plan.flush_every
    max_attempts, progress = plan.max_attempts, plan.progress
    sink: LeRobotWriter | BackgroundWriter = writer
    try:  # until the collection loop's own clean-up takes over
        done = done_before = writer.meta.total_episodes
        frames_before = writer.meta.total_frames
        if plan.background_writer:
            sink = BackgroundWriter(writer, output=replacing or out)  # it holds out's lock too
        attempt = int(meta["next_attempt"])
        # the runner: episodes of seed + attempt, in order, from this process or from workers;
        # without --only-success every attempt is kept, so exactly the missing ones are asked for
        # (none run ahead and are dropped)
        last = max_attempts if only_success else min(max_attempts, attempt + episodes - done)
        stream = recorded_episodes(
            plan.source, (seed + a for a in range(attempt, max(attempt, last))),
            workers=plan.workers,
            options=RunOptions(stop_after_success=plan.stop_after_success,
                               max_steps=plan.max_steps),
            recording=Recording(render=setup.camera is not None, camera=setup.camera,
                                sim_state="sim_state" in features),
            env=env if plan.workers == 1 else None)
    except BaseException:  # Ctrl-C or a kill while setting up
        _abandon_setup(sink, env, out, new=not resume)
        raise
    began, frames, successes, attempts_now = time.perf_counter(), 0, 0, 0
    bar = progress_bar(total=episodes, initial=done, desc=f"collect {task}", unit="episode",
                       disable=not progress)
    pending = 0

    def write_meta() -> None:
        meta["next_attempt"] = attempt
        try:
            replace_text(out / PROJECT_META, json.dumps(meta, indent=2))
        except OSError as err:
            raise _MetaWriteError(describe_write_failure(err)) from err

    failure: DatasetWriteError | None = None  # the first write failure: it says why
    kept: int | None = None  # episodes on disk after it (None: not known yet)
    writer_failed = False  # the sink failed (and rolled back): an in-process one has no more
    sigterm = contextlib.ExitStack()  # a kill stops like Ctrl-C: the finally below flushes
    sigterm.enter_context(sigterm_as_ctrl_c())
    try:
        with stream as episodes_in_order:
            while done < episodes:
                if attempt >= max_attempts:
                    raise OptionError(_gave_up(attempt, done, episodes, replacing))
                episode = next(episodes_in_order)
                attempt += 1
                attempts_now += 1
                successes += episode.success
                meta["attempts_succeeded"] = (int(meta.get("attempts_succeeded", 0))
                                              + episode.success)
                if only_success and not episode.success:
                    continue
                recorded = episode_frames(episode, spec, features, image_name)
                if noise:  # DART: the clean action labels (asked once per step), the noisy
                    recorded[EXECUTED_KEY] = recorded["action"]  # executed
                    recorded["action"] = np.asarray(episode.labels, dtype=np.float32)
                with signals_deferred():  # in the dataset and in the record, or in neither
                    sink.add_episode(recorded, spec.description)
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
                bar.set_postfix(success=f"{successes / attempts_now:.2f}", refresh=False)
                bar.update(1)  # after the postfix: a log's line shows both
    except DatasetWriteError as err:
        failure, kept, writer_failed = err, err.kept, True
    except _MetaWriteError as err:  # the dataset itself is intact
        failure = DatasetWriteError(err.reason, None, out)
    finally:
        sigterm.close()
        bar.close()
        try:
            failure, kept = _finalize_sink(sink, writer_failed, failure, kept)
            if failure is None:
                try:
                    write_meta()
                except _MetaWriteError as err:
                    failure, kept = DatasetWriteError(err.reason, done, out), done
        finally:
            env.close()
        if failure is not None:
            failure_text = _after_failure(out, meta, failure, kept, resume, replacing)
        elif done == 0 and not resume:  # nothing collected: leave no empty dataset behind
            shutil.rmtree(out, ignore_errors=True)
    if failure is not None:
        raise OptionError(failure_text)
    seconds = time.perf_counter() - began
    total_attempts = int(meta["next_attempt"])
    return {"task": task, "episodes": done, "frames": frames_before + frames,
            "attempts": total_attempts, "first_seed": seed,
            "shard": str(recorded_plan(meta["shard"]).shard) if "shard" in meta else None,
            "success_rate": int(meta.get("attempts_succeeded", 0)) / max(total_attempts, 1),
            "new_episodes": done - done_before, "new_frames": frames,
            "new_attempts": attempts_now, "new_success_rate": successes / max(attempts_now, 1),
            "seconds": seconds, "steps_per_s": frames / seconds if seconds else 0.0}


def _check_request(spec: TaskSpec, episodes: int | None, policy: ActFn | PolicySource | None,
                   seed: int | None, video: bool | None, camera: str | None,
                   image_format: str | None, max_steps: int | None,
                   stop_after_success: int | None, resume: bool, overwrite: bool,
                   workers: int, shard: Shard | str | None) -> None:
    """Refuse contradictory or out-of-range options before anything is opened."""
    if episodes is not None and episodes < 1:
        raise OptionError(f"{param('episodes')} must be at least 1, got {episodes}")
    if policy is None:
        raise NdpError("no policy given")
    if resume and overwrite:
        raise OptionError(f"{param('resume', True)} and {param('overwrite', True)} contradict "
                          f"each other")
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise OptionError(f"{param('workers')} must be an integer >= 1, got {workers!r}")
    if shard is not None:
        parse_shard(shard)
    _check_options(spec, seed, max_steps, stop_after_success)
    if camera is not None and not video and not resume:  # a resume checks the recorded one
        raise OptionError(f"{param('camera')} {camera} needs {param('video', True)}")
    _check_image_format(image_format, bool(video) or resume)


def check_action_noise(noise: float | Sequence[float] | None,
                       act_dim: int) -> list[float] | None:
    """DART's noise scales as a list (one per action entry), or None when not given.

    Actions live in ``[-1, 1]`` and the noisy action is clipped to it: above the range's
    half-width (:data:`MAX_ACTION_NOISE`) the clipping, not the noise, decides much of what
    is executed, and the recorded ``executed_action`` is no longer the action plus Gaussian
    noise that DART assumes, so such a scale is refused rather than recorded as DART.

    Raises:
        NdpError: A scale that is negative, not finite, above :data:`MAX_ACTION_NOISE`, or a
            list of the wrong length.
    """
    if noise is None:
        return None
    values = [noise] if isinstance(noise, int | float) else list(noise)
    try:
        values = [float(v) for v in values]
    except (TypeError, ValueError):
        raise OptionError(f"{param('action_noise')} must be numbers, got {noise!r}") from None
    if len(values) not in (1, act_dim):
        raise OptionError(f"{param('action_noise')} takes one scale or one per action entry "
                          f"({act_dim}), "
                       f"got {len(values)}")
    if not all(math.isfinite(v) and v >= 0 for v in values):
        raise OptionError(f"{param('action_noise')} scales must be finite and >= 0, got {noise!r}")
    too_big = [v for v in values if v > MAX_ACTION_NOISE]
    if too_big:
        raise OptionError(f"{param('action_noise')} scale {too_big[0]:g} is above "
                          f"{MAX_ACTION_NOISE:g}: "
                       f"actions live in [-1, 1], so clipping would turn the noise into "
                       f"+-1 actions; give scales from 0 to {MAX_ACTION_NOISE:g}")
    values = values * act_dim if len(values) == 1 else values
    return values if any(values) else []


def _check_labeller(source) -> None:
    """Refuse (one line) a DART source whose clean action is not a label of the state alone.

    An expert or a function of ``s`` labels a visited state whatever happened before; a
    policy with memory (a checkpoint's plan queue) would label it with its own history.
    """
    if not isinstance(source, ExpertSource | LoadedPolicy):
        raise OptionError(f"{param('action_noise')} needs an expert (or a function of the state) "
                          f"to label "
                       "the visited states")


def _gave_up(attempt: int, done: int, episodes: int, replacing: Path | None) -> str:
    """The message of an ``--only-success`` collection that ran out of attempts."""
    kept_old = f"; the existing {replacing} is kept" if replacing else ""
    return (f"gave up after {attempt} attempts: {done} of {episodes} episodes collected "
            f"(success rate too low for {param('only_success', True)}){kept_old}")


def _abandon_setup(sink: LeRobotWriter | BackgroundWriter, env: Any, out: Path,
                   new: bool) -> None:
    """Undo a collection's set-up: stop the writer, close the env, remove a new dataset."""
    with contextlib.suppress(Exception):
        if isinstance(sink, BackgroundWriter):
            sink.finalize()
    with contextlib.suppress(Exception):
        env.close()
    if new:  # created empty a moment ago: nothing collected, nothing left behind
        shutil.rmtree(out, ignore_errors=True)


def _finalize_sink(sink: LeRobotWriter | BackgroundWriter, writer_failed: bool,
                   failure: DatasetWriteError | None, kept: int | None,
                   ) -> tuple[DatasetWriteError | None, int | None]:
    """Finish the writer (a worker is stopped even after a failure); the first failure."""
    try:
        if not writer_failed or isinstance(sink, BackgroundWriter):
            sink.finalize()
    except DatasetWriteError as err:
        failure = failure or err
        kept = err.kept if kept is None else kept
    return failure, kept


def _after_failure(out: Path, meta: dict, failure: DatasetWriteError, kept: int | None,
                   resume: bool, replacing: Path | None) -> str:
    """Leave ``out`` as its last good flush (or remove it when it holds nothing); the message."""
    if kept is None:  # unknown (the writer process died): as the files say
        drop_unfinished_files(out)
        kept = _episodes_in(out)
    removed = kept == 0 and not resume
    if removed:  # nothing collected: leave no empty dataset behind
        shutil.rmtree(out, ignore_errors=True)
    else:
        with contextlib.suppress(NdpError, OSError):  # resume reconciles otherwise
            _reconcile_meta(out, meta, kept, rewind=True)
            replace_text(out / PROJECT_META, json.dumps(meta, indent=2))
    return _failure_message(failure.reason, kept, out, removed, failure.rollback_problem,
                            replacing)


class _MetaWriteError(Exception):
    """``meta/ndp_il.json`` could not be written (its previous version is intact)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def _episodes_in(root: Path) -> int:
    """``total_episodes`` of ``info.json`` (0 when it cannot be read)."""
    try:
        return int(json.loads((root / INFO_FILE).read_text())["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0
