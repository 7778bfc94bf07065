"""Rollout evaluation of robot checkpoints: success rate with a Wilson interval, in parallel.

Notation: ``n`` episodes, episode ``i`` resets with seed ``seed + i`` (the default seed,
:data:`DEFAULT_EVAL_SEED`, is far from the collection seeds, and seeds that overlap the
checkpoint's demonstration seeds are refused). Success is the task spec's predicate, through
:func:`ndp_il.envs.rollout.run_episode`, exactly as the experts are scored. The 95 % interval
is Wilson's score interval, which stays inside [0, 1] and is sensible at 0 or n successes.

Episodes run through the one episode runner (:func:`ndp_il.envs.runner.run_episodes`, which
the experts' evaluation uses too), the checkpoint given to it as a :class:`CheckpointSource`:
``workers`` processes each load the policy and build an env once; every episode depends only
on its seed, so any worker count gives the same per-episode results, in seed order.
A source with a ``check()`` (a checkpoint, a LeRobot policy) is loaded once in this process
first and checked against the task, so that a policy that cannot act there is one line before
the progress bar and the workers start, not a traceback from inside a worker.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ndp_il.core.children import start_fork_server, worth_children
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.envs.runner import ActingPolicy, RunOptions, run_episodes

DEFAULT_EVAL_SEED = 1_000_000
Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n``."""
    if n <= 0:
        raise ValueError("n must be positive")
    p = successes / n
    denominator = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


@dataclass(frozen=True)
class CheckpointSource:
    """A robot checkpoint as a :class:`~ndp_il.envs.runner.PolicySource` (picklable).

    Attributes:
        checkpoint: The checkpoint folder.
        task: Its task.
        device: Torch device of the policy.
        camera: The camera stream it reads (``observation.images.`` stripped; None: states).
    """

    checkpoint: str
    task: str
    device: str = "cpu"
    camera: str | None = None
    observation_order: tuple[int, ...] | None = None

    def check(self) -> None:
        """Build the policy once here and refuse (one line) one that does not fit the task.

        Run in the parent before any episode starts (:func:`evaluate_source`): a checkpoint
        whose ``config.json`` names another task than the policy spec it was built from
        would otherwise fail at its first step inside a worker, with a tensor-size traceback.

        Raises:
            NdpError: The policy's task, observation or action size is not the task's.
        """
        from ndp_il.envs.registry import task_spec
        from ndp_il.training.checkpoint import load_model

        built = load_model(self.checkpoint, self.device)[0].spec
        spec = task_spec(self.task)
        if (built.task not in (None, self.task)
                or (built.obs_dim, built.act_dim) != (spec.obs_dim, spec.act_dim)):
            made_for = built.task or "data of no task"
            raise NdpError(f"{self.checkpoint}: its policy was built for {made_for} "
                           f"(observation {built.obs_dim}, action {built.act_dim}), not for "
                           f"{self.task} (observation {spec.obs_dim}, action {spec.act_dim}); "
                           f"config.json contradicts its policy_spec")

    def build(self, env) -> ActingPolicy:
        """Load the policy (once per process) and bind it to ``env``."""
        from ndp_il.training.checkpoint import load_model

        policy, _, _ = load_model(self.checkpoint, self.device)
        return ActingPolicy(reordered(policy.env_policy(env), self.observation_order),
                            policy.reset)


def reordered(act, order: tuple[int, ...] | None):
    """``act`` fed ``s[order]`` (a policy of no task sees ``[observation.state, environment]``)."""
    if order is None:
        return act
    index = np.asarray(order)
    return lambda s: act(np.asarray(s)[index])


def task_observation_order(layout: dict, task: str) -> tuple[int, ...] | None:
    """How ``task``'s ``s`` maps onto a policy trained on data of no task, or a one-line refusal.

    The policy saw ``[observation.state, environment_state]`` of a dataset of the task,
    stored in one of the task's layouts (:class:`~ndp_il.envs.observation_layout.
    ObservationLayout`); the task's ``s`` reordered by that layout is what it saw.

    Args:
        layout: The checkpoint's data layout (``state_dim``, ``environment_dim``, ``act_dim``).
        task: The task to evaluate in.

    Returns:
        The index of ``s`` in the policy's order (None: ``s`` as it is).

    Raises:
        NdpError: When the sizes match neither layout of the task's data.
    """
    from ndp_il.envs.observation_layout import ObservationLayout
    from ndp_il.envs.registry import task_spec

    spec = task_spec(task)
    sizes = tuple(int(layout.get(key, -1)) for key in ("state_dim", "environment_dim",
                                                         "act_dim"))
    try:
        if sizes[2] != spec.act_dim:
            raise NdpError(f"{sizes[2]} action entries, {task} has {spec.act_dim}")
        stored = ObservationLayout.for_sizes(spec, sizes[0], sizes[1])
    except NdpError as err:
        raise NdpError(f"the checkpoint's features do not match {task}: {err}") from None
    return stored.order if stored.has_environment else None


def check_seeds(seed: int, episodes: int, demo_seeds) -> None:
    """Refuse evaluation seeds ``[seed, seed + episodes)`` that overlap the demonstrations'."""
    if demo_seeds is None:
        return
    low, high = int(demo_seeds[0]), int(demo_seeds[1])
    if seed < high and low < seed + episodes:
        raise NdpError(f"evaluation seeds {seed}..{seed + episodes - 1} overlap the "
                       f"demonstration seeds {low}..{high - 1}; choose {param('seed')} >= {high} "
                       f"(default {DEFAULT_EVAL_SEED})")


def evaluate_robot_checkpoint(checkpoint: str | Path, *, task: str | None = None,
                              episodes: int = 100, seed: int = DEFAULT_EVAL_SEED,
                              workers: int | None = None, video_dir: Path | None = None,
                              video_episodes: int = 3, device: str = "cpu",
                              progress: bool = True, noise_scale: float = 1.0,
                              stop_at_success: bool = False) -> dict[str, Any]:
    """Roll a robot checkpoint out on ``episodes`` seeded episodes of its task.

    Args:
        checkpoint: a robot checkpoint folder.
        task: must be the checkpoint's task when given; required for a checkpoint trained on
            data of no task, whose features must then match the task's.
        episodes: number of episodes (seeds ``seed .. seed + episodes - 1``).
        seed: seed of episode 0.
        workers: processes (None: the machine's cores, at most ``episodes``, when the
            episodes have 5,000 steps or more or children run already, else 1).
        video_dir: an existing folder to write ``episode_<seed>.mp4`` of the first
            ``video_episodes`` episodes into (None: no video).
        video_episodes: episodes recorded when ``video_dir`` is given.
        device: torch device of the policy.
        progress: show a progress bar.
        noise_scale: scale of the start-position noise (1: the task as trained; 2: the
            robustness study's harder start distribution).
        stop_at_success: end an episode at its first success where success at any step is
            the task's rule (Meta-World, whose own evaluation does the same): the success
            rate is unchanged and evaluation several times faster, but returns then cover
            the steps up to the success only (the report says so). Ignored on the Jaco
            tasks, which score the last step.

    Returns:
        The report: success rate, its 95 % Wilson interval, mean return, per-episode results,
        timing.
    """
    from ndp_il.training.checkpoint import read_checkpoint_config

    config = read_checkpoint_config(checkpoint)
    if config["kind"] != "robot":
        raise NdpError(f"{checkpoint} is a {config['kind']} checkpoint, not a robot policy")
    trained_on, order = config["task"], None
    if trained_on is None:  # trained on data of no task: the task is named and must fit
        if task is None:
            raise NdpError(f"{checkpoint} was trained on a dataset of no task: name the task "
                           f"to evaluate it in ({param('task')})")
        order = task_observation_order(config.get("layout") or {}, task)
        trained_on = task
    elif task is not None and task != trained_on:
        raise OptionError(f"{param('task')} {task} contradicts the checkpoint, a policy for "
                          f"{trained_on} "
                       f"(observations and actions differ between tasks)")
    camera = config.get("camera")
    source = CheckpointSource(str(checkpoint), trained_on, device,
                              None if camera is None else
                              str(camera).removeprefix("observation.images."), order)
    record = {"model": config["model"], "checkpoint": str(checkpoint),
              "epoch": config.get("epoch"),
              "train_seed": config.get("train_config", {}).get("seed"),
              "demo_seeds": config.get("demo_seeds"),
              "seed_overlap_checked": config.get("demo_seeds") is not None}
    return evaluate_source(source, record, episodes=episodes, seed=seed, workers=workers,
                           video_dir=video_dir, video_episodes=video_episodes,
                           progress=progress, noise_scale=noise_scale,
                           stop_at_success=stop_at_success)


def evaluate_source(source, record: dict[str, Any], *, episodes: int = 100,
                    seed: int = DEFAULT_EVAL_SEED, workers: int | None = None,
                    video_dir: Path | None = None, video_episodes: int = 3,
                    progress: bool = True, noise_scale: float = 1.0,
                    stop_at_success: bool = False) -> dict[str, Any]:
    """Score any policy source (:class:`~ndp_il.envs.runner.PolicySource`) on seeded episodes.

    The options are :func:`evaluate_robot_checkpoint`'s; ``record`` (what the policy is: its
    ``model``, ``checkpoint``, ``demo_seeds``, ...) is copied into the report, and seeds that
    overlap its ``demo_seeds`` are refused.
    """
    if episodes < 1:
        raise OptionError(f"{param('episodes')} must be >= 1, got {episodes}")
    check_seeds(seed, episodes, record.get("demo_seeds"))
    check = getattr(source, "check", None)
    if check is not None:  # the policy loads and fits the task, here, before any episode
        check()
    from ndp_il.envs.registry import task_spec

    task = source.task
    # only where success at any step is the rule: stopping there cannot change the outcome
    stop_at_success = bool(stop_at_success and task_spec(task).success_at_any_step)
    if workers is None:  # the cores, where the episodes pay for the workers' start
        steps = episodes * (task_spec(task).max_steps or 500)
        workers = (os.cpu_count() or 1) if worth_children(steps) else 1
    workers = min(episodes, workers)
    if workers > 1:
        start_fork_server()  # its imports overlap what comes before the first episode
    seeds = [seed + i for i in range(episodes)]
    videos = {s: str(Path(video_dir) / f"episode_{s}.mp4") for s in seeds[:video_episodes]} \
        if video_dir is not None else {}
    options = RunOptions(noise_scale=noise_scale,
                         stop_after_success=0 if stop_at_success else None)
    bar = None
    if progress:
        from ndp_il.core.progress import progress_bar

        bar = progress_bar(total=episodes, desc=f"eval {record['model']} on {task}", unit="ep")
    began = time.perf_counter()
    try:
        results = run_episodes(source, seeds, workers=workers, options=options, videos=videos,
                               on_result=None if bar is None else lambda _: bar.update(1))
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - began
    successes = sum(r["success"] for r in results)
    low, high = wilson_interval(successes, episodes)
    return {
        "kind": "robot", **record, "task": task,
        "episodes": episodes, "seed": seed,
        "noise_scale": float(noise_scale),
        "stopped_at_success": stop_at_success,
        "success_rate": successes / episodes, "success_ci95": [low, high],
        "mean_return": float(np.mean([r["return"] for r in results])),
        "workers": workers, "wall_s": wall, "episodes_per_minute": 60.0 * episodes / wall,
        "videos": sorted(Path(v).name for v in videos.values()),
        "per_episode": results,
    }
