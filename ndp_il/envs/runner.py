"""The one episode runner: ``run_episodes(source, seeds, workers) -> results``.

Every scored rollout goes through here: a PPO expert's evaluation, a behaviour-cloned
checkpoint's (``ndp-il eval``, the report), a scripted controller's. Episode ``i`` resets with
its seed ``seeds[i]`` and the policy's ``reset()`` (an NDP clears its action queue), so an
episode depends only on its seed; torch runs with one thread in the runner, so any worker
count gives the same per-episode results, which come back in seed order.

A :class:`PolicySource` says how to build the policy in a process (``build(env)``), which
task it acts in and whether it needs camera frames; a light description (a checkpoint's
path, an expert's folder, a task's scripted teacher) is what workers should get, each loading
the policy once, while :class:`LoadedPolicy` wraps a policy that is already in memory (each
worker gets a copy of it).

Workers are forked from ndp-il's fork server (:mod:`ndp_il.core.children`), never from the
caller, whose threads may hold a lock at the moment of a fork; a caller's script needs no
``__main__`` guard, and the server has never rendered, so rendering workers (camera policies,
videos) start the same way. The policy source reaches a worker by value (cloudpickle, which
also carries an in-memory function or a class defined in the caller's script); one that
cannot be sent is refused in the caller in one line. Each worker builds its policy first and
says so (or sends back why it could not) before any episode is handed out. A worker ignores
Ctrl-C (its parent stops the pool) and ends with its parent, even after SIGKILL
(:func:`~ndp_il.core.lifeline.end_with_parent`). The parent's every wait on a worker is bounded
(:func:`~ndp_il.core.children.wait_ready`): a worker that dies or stops answering is one
:class:`~ndp_il.core.errors.NdpError` naming the worker, its episode and its exit status.

Notation: ``s`` observation, ``a`` action; a result is ``{"seed", "success", "return",
"steps"}`` with success by the task spec's predicate (:func:`ndp_il.envs.rollout.run_episode`).

Recorded episodes. :func:`record_episodes` runs the same per-process runners and pool, but
hands back whole :class:`~ndp_il.envs.rollout.Episode` s (every ``s_t``, ``a_t``, ``r_t``,
camera frames and simulator states as a :class:`Recording` asks) as a stream in seed order,
for ``ndp-il collect --workers``. Its seeds may be a lazy, long iterable (a collection with
``--only-success`` does not know how many attempts it needs): at most ``lookahead`` episodes
(default ``2 * workers``) are asked for ahead of the one being consumed, and closing the
stream stops the pool (episodes run ahead are dropped; each depends only on its seed, so
what comes back is the same for any worker count). ``workers=1`` runs in the caller's process,
in the caller's ``env`` when one is given.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import make_camera_env, make_env, scripted_teacher, task_spec
from ndp_il.envs.rollout import ActFn, Episode, run_episode


@dataclass
class ActingPolicy:
    """A policy built for one env: ``act(s) -> a``; ``reset()`` and ``begin(seed)`` per episode.

    ``begin`` receives the episode's reset seed: a policy whose randomness is the episode's
    (DART's noise) then gives the same episode in any worker. ``label`` (None: none) gives the
    clean action behind the action ``act`` last returned (DART's label), recorded in
    :attr:`~ndp_il.envs.rollout.Episode.labels`.
    """

    act: ActFn
    reset: Callable[[], Any] = lambda: None
    begin: Callable[[int], Any] = lambda seed: None
    label: Callable[[], Any] | None = None


class PolicySource(Protocol):
    """How to build a policy in a process (sent by value to worker processes).

    Attributes:
        task: The task it acts in.
        camera: The camera whose frames it reads (None: a state policy).
    """

    task: str
    camera: str | None

    def build(self, env) -> ActingPolicy:
        """The policy for ``env`` (built once per process)."""


@dataclass
class LoadedPolicy:
    """A policy already in memory (a worker gets a copy: it must pickle with cloudpickle)."""

    task: str
    act: ActFn
    reset: Callable[[], Any] = lambda: None
    camera: str | None = None

    def build(self, env) -> ActingPolicy:  # noqa: D102 - the protocol's
        return ActingPolicy(self.act, self.reset)


@dataclass(frozen=True)
class ScriptedSource:
    """The task's scripted controller (:attr:`~ndp_il.envs.registry.TaskSpec.teacher`)."""

    task: str
    camera: str | None = None

    def build(self, env) -> ActingPolicy:  # noqa: D102 - the protocol's
        teacher = scripted_teacher(self.task)
        return ActingPolicy(lambda s: teacher(env, s))


@dataclass(frozen=True)
class RunOptions:
    """How the episodes run (the same in every process).

    Attributes:
        noise_scale: Scale of the start-position noise (1: the task; 2: the robustness
            study's harder start distribution).
        stop_after_success: End an episode this many steps after its first success (None: to
            the end).
        max_steps: At most this many steps per episode (None: the task's length).
    """

    noise_scale: float = 1.0
    stop_after_success: int | None = None
    max_steps: int | None = None


@dataclass(frozen=True)
class Recording:
    """What :func:`record_episodes` keeps of an episode besides ``s``, ``a``, ``r``, success.

    Attributes:
        render: Record the frames of ``camera`` (the episodes then run in a rendering env).
        camera: The camera (None: the task's default one).
        legacy_camera: An unknown ``camera`` names a stream recorded before cameras were
            (:func:`~ndp_il.envs.registry.make_camera_env`'s ``legacy``).
        sim_state: Record the simulator state ``[qpos, qvel]`` at every ``s_t``.
    """

    render: bool = False
    camera: str | None = None
    legacy_camera: bool = False
    sim_state: bool = False


class _EpisodeRunner:
    """One process's policy and env (built once), running episodes by seed.

    ``env``: run in this env (the caller's, which it keeps) instead of one made here.
    """

    def __init__(self, source: PolicySource, options: RunOptions,
                 recording: Recording | None = None, env: Any = None) -> None:
        import torch

        torch.set_num_threads(1)
        self.source, self.options = source, options
        self.recording = recording or Recording()
        self.spec = task_spec(source.task)
        self.owns_env = env is None
        if env is not None:
            self.env = env
        elif self.recording.render:  # the frames to record (a camera policy reads them too)
            self.env, _ = make_camera_env(source.task, None,
                                          self.recording.camera or source.camera,
                                          legacy=self.recording.legacy_camera,
                                          noise_scale=options.noise_scale)
        elif source.camera is not None:  # render the camera the policy was trained on
            self.env, _ = make_camera_env(source.task, None, source.camera,
                                          noise_scale=options.noise_scale)
        else:
            self.env = make_env(source.task, noise_scale=options.noise_scale)
        self.policy = source.build(self.env)

    def record(self, seed: int) -> Episode:
        """Episode ``seed`` with everything :attr:`recording` asks for."""
        self.policy.reset()
        self.policy.begin(seed)
        return run_episode(self.env, self.policy.act, seed,
                           success_at_any_step=self.spec.success_at_any_step,
                           max_steps=self.options.max_steps,
                           stop_after_success=self.options.stop_after_success,
                           render=self.recording.render,
                           record_sim_state=self.recording.sim_state,
                           label=self.policy.label)

    def episode(self, seed: int, video: str | None = None) -> dict[str, Any]:
        env = self.env
        separate = video is not None and self.source.camera is None
        if separate:  # a state policy's video: a rendering env of its own
            env, _ = make_camera_env(self.source.task, seed, None,
                                     noise_scale=self.options.noise_scale)
        self.policy.reset()
        self.policy.begin(seed)
        try:
            ep = run_episode(env, self.policy.act, seed,
                             success_at_any_step=self.spec.success_at_any_step,
                             render=video is not None, max_steps=self.options.max_steps,
                             stop_after_success=self.options.stop_after_success)
            if video is not None:
                from ndp_il.envs.video import write_mp4

                write_mp4(video, ep.images, self.spec.control_hz)
        finally:
            if separate:
                env.close()
        return {"seed": seed, "success": bool(ep.success), "return": ep.total_reward,
                "steps": len(ep)}

    def close(self) -> None:
        if self.owns_env:
            self.env.close()


_RUNNER: _EpisodeRunner | None = None


def _as_worker() -> None:
    """Set a worker's signals: Ctrl-C is the parent's; SIGTERM ends it quietly.

    SIGTERM comes from the pool's stop, or from the lifeline when the parent dies.
    """
    import signal

    from ndp_il.core.lifeline import end_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    end_with_parent(signal.SIGTERM)


def _pack_source(source: PolicySource) -> bytes:
    """``source`` as bytes for a worker (by value where it must be).

    Raises:
        NdpError: It cannot be sent (an in-memory policy holding an env, say).
    """
    import cloudpickle

    try:
        return cloudpickle.dumps(source)
    except Exception as err:  # noqa: BLE001 - any pickling failure is the same refusal
        detail = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise NdpError(f"the policy cannot be sent to worker processes ({detail}): run it "
                       f"with one worker, or give a source that loads it in each worker"
                       ) from None


def _worker_error(err: BaseException) -> BaseException:
    """``err`` as it can cross the pipe: itself when it pickles, else an NdpError of one line."""
    import pickle

    try:
        pickle.loads(pickle.dumps(err))
        return err
    except Exception:  # noqa: BLE001
        text = str(err).strip().splitlines()
        return NdpError(f"{type(err).__name__}: {text[0] if text else ''}".rstrip(": "))


def _run_one(job: tuple[int, str | None]) -> dict[str, Any]:
    assert _RUNNER is not None
    return _RUNNER.episode(*job)


def _record_one(seed: int) -> Episode:
    assert _RUNNER is not None
    return _RUNNER.record(seed)


def _serve(connection, task: Callable[[Any], Any], source: bytes, options: RunOptions,
           recording: Recording | None) -> None:
    """A worker's loop: build the runner and say so, then answer each job until told to stop.

    The first message is ``(True, None)`` once the policy is built, or ``(False, error)``.
    An exception of a job is sent back (as an :class:`NdpError` when it does not pickle) and
    raised by the parent in the job's place.
    """
    global _RUNNER
    import pickle

    _as_worker()
    try:
        _RUNNER = _EpisodeRunner(pickle.loads(source), options, recording)
        reply: tuple[bool, Any] = (True, None)
    except Exception as err:  # noqa: BLE001 - every failure goes back to the parent
        reply = (False, _worker_error(err))
    connection.send(reply)
    if not reply[0]:
        return
    while True:
        try:
            job = connection.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if job is None:
            return
        try:
            reply = (True, task(job))
        except Exception as err:  # noqa: BLE001 - every failure goes back to the parent
            reply = (False, _worker_error(err))
        connection.send(reply)


def _describe_job(job: Any) -> str:
    seed = job[0] if isinstance(job, tuple) else job
    return f"running the episode of seed {seed}"


class _WorkerPool:
    """Worker processes, each with its own pipe, running jobs in order of submission.

    Not :class:`multiprocessing.Pool`: its workers share one result queue and its lock, so
    its ``terminate`` can wait forever on a worker that holds the lock while it writes a
    large result nobody reads any more (a hang), and a job of a worker that dies is never
    answered (another). Here no lock is shared: stopping ends the workers outright, and a
    worker that dies or stops answering is an error naming it, its episode and its exit
    status.
    """

    def __init__(self, task: Callable[[Any], Any], source: PolicySource, options: RunOptions,
                 workers: int, recording: Recording | None = None) -> None:
        from ndp_il.core.children import Watched, child_context, start_fork_server, wait_ready

        payload = _pack_source(source)
        start_fork_server()
        context = child_context()
        self.workers: list[Watched] = []
        try:
            for index in range(workers):
                parent_end, child_end = context.Pipe()
                process = context.Process(
                    target=_serve, args=(child_end, task, payload, options, recording),
                    name=f"ndp-il-episodes-{index + 1}", daemon=True)
                try:
                    process.start()
                finally:
                    child_end.close()
                self.workers.append(Watched(process, parent_end,
                                            f"episode worker {index + 1}/{workers}",
                                            "starting"))
                self.workers[-1].begin(f"loading the {source.task} policy")
            waiting = list(self.workers)
            while waiting:
                for worker in wait_ready(waiting):
                    ok, error = self._receive(worker)
                    if not ok:
                        raise error
                    waiting.remove(worker)
        except BaseException:
            self.stop()
            raise

    @staticmethod
    def _receive(worker: Any) -> tuple[bool, Any]:
        """Read ``worker``'s answer (an ended worker is its one-line error)."""
        try:
            return worker.connection.recv()
        except (EOFError, OSError):
            raise worker.exited() from None

    def ordered(self, jobs: Iterable[Any], window: int) -> Iterator[Any]:
        """The result of every job, in the order of ``jobs``, at most ``window`` in flight."""
        from ndp_il.core.children import wait_ready

        jobs = iter(jobs)
        idle = list(range(len(self.workers)))
        busy: dict[int, int] = {}  # worker -> index of its job
        results: dict[int, tuple[bool, Any]] = {}
        sent = yielded = 0
        exhausted = False
        while True:
            while not exhausted and idle and sent - yielded < window:
                try:
                    job = next(jobs)
                except StopIteration:
                    exhausted = True
                    break
                index = idle.pop()
                worker = self.workers[index]
                worker.begin(_describe_job(job))
                try:
                    worker.connection.send(job)
                except OSError:  # it died after its last reply: its pipe is broken
                    worker.doing = "waiting for its next episode"
                    raise worker.exited() from None
                busy[index] = sent
                sent += 1
            if yielded in results:
                ok, value = results.pop(yielded)
                yielded += 1
                if not ok:
                    raise value
                yield value
                continue
            if not busy:
                return
            for worker in wait_ready([self.workers[i] for i in busy]):
                index = self.workers.index(worker)
                results[busy.pop(index)] = self._receive(worker)
                idle.append(index)

    def stop(self) -> None:
        """End every worker now (an episode running is dropped) and wait for them."""
        for worker in self.workers:
            if worker.process.is_alive():
                worker.process.terminate()
            worker.connection.close()
        for worker in self.workers:
            worker.process.join(5)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()

    def __enter__(self) -> _WorkerPool:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def run_episodes(source: PolicySource, seeds: Sequence[int], *, workers: int = 1,
                 options: RunOptions | None = None, videos: dict[int, str] | None = None,
                 on_result: Callable[[dict[str, Any]], None] | None = None,
                 ) -> list[dict[str, Any]]:
    """Run one episode per seed of ``source``'s policy; the results in seed order.

    Args:
        source: The policy (see :class:`PolicySource`).
        seeds: Reset seeds, one episode each.
        workers: Processes (1: this one; more need a source that can be sent).
        options: Noise scale and early stop (default: the task as it is).
        videos: MP4 paths of the episodes to record, by seed.
        on_result: Called with each result as it arrives (a progress bar).

    Returns:
        ``[{"seed", "success", "return", "steps"}, ...]`` in the order of ``seeds``.

    Raises:
        NdpError: No seeds, or a non-finite action.
    """
    if len(seeds) == 0:
        raise NdpError("no episodes to run (give at least one seed)")
    options = options or RunOptions()
    videos = videos or {}
    jobs = [(int(s), videos.get(int(s))) for s in seeds]
    workers = max(1, min(int(workers), len(jobs)))
    results: list[dict[str, Any]] = []
    if workers == 1:
        import torch

        threads = torch.get_num_threads()
        runner = _EpisodeRunner(source, options)
        try:
            for job in jobs:
                results.append(runner.episode(*job))
                if on_result is not None:
                    on_result(results[-1])
        finally:
            runner.close()
            torch.set_num_threads(threads)
        return results
    with _WorkerPool(_run_one, source, options, workers) as pool:
        for result in pool.ordered(jobs, window=2 * workers):
            results.append(result)
            if on_result is not None:
                on_result(result)
    return results


def record_episodes(source: PolicySource, seeds: Iterable[int], *, workers: int = 1,
                    options: RunOptions | None = None, recording: Recording | None = None,
                    env: Any = None, lookahead: int | None = None) -> Iterator[Episode]:
    """Record one episode per seed of ``source``'s policy: a stream in the order of ``seeds``.

    Args:
        source: The policy (see :class:`PolicySource`); with ``workers > 1`` it is sent to
            each worker by value.
        seeds: Reset seeds, one episode each; may be lazy and long (only what is consumed,
            plus ``lookahead``, is run).
        workers: Processes (1: this one).
        options: Noise scale, early stop and step cap (default: the task as it is).
        recording: Frames and simulator states to record (default: neither).
        env: With ``workers=1``, run in this env (the caller keeps it) instead of a new one.
        lookahead: Episodes asked of the pool ahead of the one consumed (default
            ``2 * workers``).

    Yields:
        The :class:`~ndp_il.envs.rollout.Episode` of every seed, in order. Closing the stream
        (or an error) stops the pool.

    Raises:
        NdpError: A non-finite action (from whichever process ran the episode).
    """
    options = options or RunOptions()
    workers = max(1, int(workers))
    if workers == 1:
        import torch

        threads = torch.get_num_threads()
        runner = _EpisodeRunner(source, options, recording, env)
        try:
            for seed in seeds:
                yield runner.record(int(seed))
        finally:
            runner.close()
            torch.set_num_threads(threads)
        return
    window = max(workers, lookahead or 2 * workers)
    with _WorkerPool(_record_one, source, options, workers, recording) as pool:
        yield from pool.ordered((int(seed) for seed in seeds), window)


@contextlib.contextmanager
def recorded_episodes(source: PolicySource, seeds: Iterable[int], **kwargs: Any,
                      ) -> Iterator[Iterator[Episode]]:
    """:func:`record_episodes` as a context: the stream (and its pool) ends with the block."""
    stream = record_episodes(source, seeds, **kwargs)
    try:
        yield stream
    finally:
        stream.close()


def evaluate_policy(task: str, policy: ActFn, episodes: int, seed: int, *,
                    progress: bool = False, reset: Callable[[], Any] | None = None,
                    noise_scale: float = 1.0, workers: int = 1) -> dict[str, Any]:
    """Success rate and mean return of an in-memory ``policy`` over seeded episodes.

    Args:
        task: A task name.
        policy: ``s -> a``.
        episodes: Number of episodes; episode ``i`` resets with ``seed + i``.
        seed: Seed of episode 0.
        progress: Show a progress bar.
        reset: Called before every episode (a policy's ``reset()``, which clears an action
            queue).
        noise_scale: Scale of the start-position noise (see :func:`make_env`).
        workers: Processes (the policy reaches each by value, as a copy).

    Returns:
        ``{"success_rate", "mean_return", "episodes", "noise_scale", "per_episode": [{"seed",
        "success", "return", "steps"}, ...]}``.
    """
    task_spec(task)
    if episodes < 1:
        raise NdpError(f"episodes must be >= 1, got {episodes}")
    bar = None
    if progress:
        from ndp_il.core.progress import progress_bar

        bar = progress_bar(total=episodes, desc=f"eval {task}", unit="ep")
    source = LoadedPolicy(task, policy, reset or (lambda: None))
    try:
        per_episode = run_episodes(source, [seed + i for i in range(episodes)], workers=workers,
                                   options=RunOptions(noise_scale=float(noise_scale)),
                                   on_result=None if bar is None else lambda _: bar.update(1))
    finally:
        if bar is not None:
            bar.close()
    return {"success_rate": sum(e["success"] for e in per_episode) / episodes,
            "mean_return": sum(e["return"] for e in per_episode) / episodes,
            "episodes": episodes, "noise_scale": float(noise_scale),
            "per_episode": per_episode}
