"""``ndp-il eval`` of an ``ndp-il rl train`` run: its latest policy on seeded episodes.

Notation as in :mod:`ndp_il.rl.acting`: the run's deterministic chunk policy (the Gaussian's
mean, ``a_j = clip(mu_j)``) with its frozen observation statistics, as an
:class:`~ndp_il.rl.acting.RLSource` scored by :func:`ndp_il.evaluation.robots.evaluate_source`
(the one episode runner; episode ``i`` resets with ``seed + i``, 1,000,000 by default). Seeds
a training episode of the run reset with are refused (exactly, from its checkpoint).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

from ndp_il.core.errors import OptionError, param
from ndp_il.evaluation.robots import DEFAULT_EVAL_SEED, evaluate_source
from ndp_il.rl.acting import CHECKPOINT, RLSource, check_training_seeds, run_record


def evaluate_rl_run(folder: str | os.PathLike, *, task: str | None = None,
                    episodes: int = 100, seed: int | None = None, device: str = "cpu",
                    **options: Any) -> dict[str, Any]:
    """Score an RL run's final (latest) policy as ``ndp-il eval`` scores any checkpoint.

    The options are :func:`~ndp_il.evaluation.robots.evaluate_robot_checkpoint`'s; the policy
    acts deterministically (the Gaussian's mean) with the run's frozen statistics.

    Raises:
        NdpError: Not an RL run, a contradicting ``task``, or seeds a training episode used.
    """
    record = run_record(folder)
    settings = record["settings"]
    if task is not None and task != settings["task"]:
        raise OptionError(f"{param('task')} {task} contradicts the checkpoint, an RL run on "
                          f"{settings['task']}")
    seed = DEFAULT_EVAL_SEED if seed is None else int(seed)
    check_training_seeds(folder, seed, episodes)
    with open(Path(folder) / CHECKPOINT / "state.pkl", "rb") as f:
        steps = int(pickle.load(f)["num_timesteps"])  # noqa: S301 - our own file
    about = {"model": f"rl-{settings['algo']}", "checkpoint": str(folder),
             "algo": settings["algo"], "train_seed": settings["seed"], "steps": steps,
             "finished": steps >= int(settings["steps"]), "demo_seeds": None,
             "seed_overlap_checked": True}
    return evaluate_source(RLSource(str(folder), settings["task"], device), about,
                           episodes=episodes, seed=seed, **options)
