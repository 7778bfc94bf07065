"""Rollout evaluation of robot checkpoints: success rate with a Wilson interval, in parallel.

Notation: ``n`` episodes, episode ``i`` resets with seed ``seed + i`` (the default seed,
:data:`DEFAULT_EVAL_SEED`, is far from the collection seeds, and seeds that overlap the
checkpoint's demonstration seeds are refused). Success is the task spec's predicate, through
:func:`ndp_il.envs.rollout.run_episode`, exactly as the experts are scored. The 95 % interval
is Wilson's score interval, which stays inside [0, 1] and is sensible at 0 or n successes.

Parallelism: ``workers`` processes (one torch thread each) each build the policy and an env
once and run whole episodes. They are forked where the platform can, as torch's DataLoader
does, so a caller's script needs no ``__main__`` guard; but spawned when they render (camera
policies, ``--video``), because an EGL context of the caller does not survive a fork (the
child's renderer hangs), so a script that renders in parallel needs the guard. Results are put
back in episode order. Every episode depends only on its seed (the policy is ``reset()`` and
the env ``reset(seed)``), and evaluation always runs torch with one thread, so any worker count
gives the same per-episode results.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ndp_il.core.errors import NdpError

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


class _Runner:
    """One process's policy and env (built once), running episodes by seed."""

    def __init__(self, checkpoint: str, task: str, device: str, noise_scale: float = 1.0,
                 stop_at_success: bool = False):
        import torch

        from ndp_il.envs.registry import make_camera_env, make_env, task_spec
        from ndp_il.training.checkpoint import load_model

        torch.set_num_threads(1)
        self.policy, _, _ = load_model(checkpoint, device)
        self.spec = task_spec(task)
        self.task = task
        self.noise_scale = noise_scale
        self.stop_after = 0 if stop_at_success else None
        if self.policy.uses_images:  # render the camera the policy was trained on
            camera = str(self.policy.camera).removeprefix("observation.images.")
            self.env, _ = make_camera_env(task, None, camera, noise_scale=noise_scale)
        else:
            self.env = make_env(task, noise_scale=noise_scale)
        self.act = self.policy.env_policy(self.env)

    def episode(self, seed: int, video: str | None = None) -> dict[str, Any]:
        from ndp_il.envs.rollout import run_episode

        env, act = self.env, self.act
        separate = video is not None and not self.policy.uses_images
        if separate:
            from ndp_il.envs.registry import make_camera_env

            env, _ = make_camera_env(self.task, seed, None, noise_scale=self.noise_scale)
        self.policy.reset()
        try:
            ep = run_episode(env, act, seed, success_at_any_step=self.spec.success_at_any_step,
                             render=video is not None, stop_after_success=self.stop_after)
            if video is not None:
                from ndp_il.evaluation.video import write_mp4

                write_mp4(video, ep.images, self.spec.control_hz)
        finally:
            if separate:
                env.close()
        return {"seed": seed, "success": bool(ep.success), "return": ep.total_reward,
                "steps": len(ep)}


_RUNNER: _Runner | None = None


def _end_with_parent(parent: int) -> None:
    """Make a worker end quietly with its parent (Linux ``PR_SET_PDEATHSIG``).

    The parent handles Ctrl-C and SIGTERM (it stops the pool); a worker ignores SIGINT, dies
    silently on SIGTERM (the pool's terminate), and gets SIGTERM when the parent dies, even by
    SIGKILL, instead of printing a BrokenPipeError traceback when it next reports a result.
    """
    import ctypes
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    except (OSError, AttributeError):  # not Linux: the pool's own clean-up only
        pass
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _init_worker(checkpoint: str, task: str, device: str, noise_scale: float,
                 stop_at_success: bool, parent: int) -> None:
    global _RUNNER
    _end_with_parent(parent)
    _RUNNER = _Runner(checkpoint, task, device, noise_scale, stop_at_success)


def _run_one(job: tuple[int, str | None]) -> dict[str, Any]:
    assert _RUNNER is not None
    return _RUNNER.episode(*job)


def check_seeds(seed: int, episodes: int, demo_seeds) -> None:
    """Refuse evaluation seeds ``[seed, seed + episodes)`` that overlap the demonstrations'."""
    if demo_seeds is None:
        return
    low, high = int(demo_seeds[0]), int(demo_seeds[1])
    if seed < high and low < seed + episodes:
        raise NdpError(f"evaluation seeds {seed}..{seed + episodes - 1} overlap the "
                       f"demonstration seeds {low}..{high - 1}; choose --seed >= {high} "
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
        task: must be the checkpoint's task when given.
        episodes: number of episodes (seeds ``seed .. seed + episodes - 1``).
        seed: seed of episode 0.
        workers: processes (None: the machine's cores, at most ``episodes``).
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
    trained_on = config["task"]
    if task is not None and task != trained_on:
        raise NdpError(f"--task {task} contradicts the checkpoint, a policy for {trained_on} "
                       f"(observations and actions differ between tasks)")
    if episodes < 1:
        raise NdpError(f"--episodes must be >= 1, got {episodes}")
    check_seeds(seed, episodes, config.get("demo_seeds"))
    from ndp_il.envs.registry import task_spec

    # only where success at any step is the rule: stopping there cannot change the outcome
    stop_at_success = bool(stop_at_success and task_spec(trained_on).success_at_any_step)
    workers = min(episodes, workers or os.cpu_count() or 1)
    seeds = [seed + i for i in range(episodes)]
    recorded = set(seeds[:video_episodes]) if video_dir is not None else set()
    jobs = [(s, str(Path(video_dir) / f"episode_{s}.mp4") if s in recorded else None)
            for s in seeds]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=episodes, desc=f"eval {config['model']} on {trained_on}", unit="ep")
    began = time.perf_counter()
    results: list[dict] = []
    try:
        if workers == 1:
            import torch

            threads = torch.get_num_threads()
            runner = _Runner(str(checkpoint), trained_on, device, noise_scale, stop_at_success)
            try:
                for job in jobs:
                    results.append(runner.episode(*job))
                    if bar is not None:
                        bar.update(1)
            finally:
                runner.env.close()
                torch.set_num_threads(threads)
        else:
            renders = video_dir is not None or config.get("camera") is not None
            method = "fork" if "fork" in multiprocessing.get_all_start_methods() and \
                not renders else "spawn"
            context = multiprocessing.get_context(method)
            with context.Pool(workers, initializer=_init_worker,
                              initargs=(str(checkpoint), trained_on, device,
                                        noise_scale, stop_at_success, os.getpid())) as pool:
                for result in pool.imap(_run_one, jobs, chunksize=1):
                    results.append(result)
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - began
    successes = sum(r["success"] for r in results)
    low, high = wilson_interval(successes, episodes)
    return {
        "kind": "robot", "model": config["model"], "task": trained_on,
        "checkpoint": str(checkpoint), "epoch": config.get("epoch"),
        "train_seed": config.get("train_config", {}).get("seed"),
        "episodes": episodes, "seed": seed, "demo_seeds": config.get("demo_seeds"),
        "seed_overlap_checked": config.get("demo_seeds") is not None,
        "noise_scale": float(noise_scale),
        "stopped_at_success": stop_at_success,
        "success_rate": successes / episodes, "success_ci95": [low, high],
        "mean_return": float(np.mean([r["return"] for r in results])),
        "workers": workers, "wall_s": wall, "episodes_per_minute": 60.0 * episodes / wall,
        "videos": sorted(Path(j[1]).name for j in jobs if j[1] is not None),
        "per_episode": results,
    }
