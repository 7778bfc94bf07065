"""The sub-step reward of a world observed once per chunk (the paper's appendix).

Notation as in :mod:`ndp_il.rl`: a chunk is ``k`` control steps planned at its first one,
``j`` the sub-step index, ``s_c`` the chunk-start observation, ``s_t`` the live one after
sub-step ``j``'s action ``a_t``.

NDP and PPO-multi observe the world (the objects and goals:
:attr:`ndp_il.envs.registry.TaskSpec.environment_index`) only at a chunk's start, so by
default the reward of each of its ``k`` sub-steps reads the world entries of ``s_c`` with the
robot's own live state (``fresh_reward`` reads the live world: the task's own reward). What
each task's stale reward reads at a sub-step:

- Meta-World (Push, Soccer, Faucet): ``evaluate_state(s, a_t)`` of the v3 env with ``s`` =
  ``s_t`` whose object and goal entries (``s[4:18]``, ``s[22:39]``) are replaced by
  ``s_c``'s; the tool centre, finger pads and contacts it reads from the simulation are live.
- Pick: the cube height ``z`` of ``s_c`` while that cube is within 0.15 m of the fingers'
  live centre of mass (``s_t[25:28]``), else 0.
- Throw: the reward of the cube of ``s_c`` (40 in the bin, else ``40 (1 - d / d0)``); the
  robot does not enter Throw's reward, so all ``k`` sub-steps of a chunk get the reward of
  the chunk's start state.

Success is never stale: an episode's success is the task's own rule on the live
``info["is_success"]`` (:meth:`ndp_il.envs.registry.TaskSpec.episode_success`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ndp_il.core.errors import NdpError, param
from ndp_il.envs.registry import task_spec


def has_stale_reward(task: str) -> bool:
    """Whether :func:`stale_world_reward` can score ``task`` (Jaco and Meta-World families)."""
    return task_spec(task).family in ("jaco", "metaworld")


def check_stale_reward(task: str) -> None:
    """Refuse a task whose reward cannot be computed from a stale world (one line)."""
    if not has_stale_reward(task):
        raise NdpError(f"task {task!r} has no stale-world reward (only the Jaco and Meta-World "
                       f"tasks do); pass {param('fresh_reward', True)}")


def stale_world_reward(env: Any, task: str, live: np.ndarray, chunk_start: np.ndarray,
                       action: np.ndarray) -> float:
    """The reward after ``action`` with the world of ``chunk_start`` and the robot of ``live``.

    Args:
        env: The task's env (after the step; its ``unwrapped`` is read).
        task: Its task name.
        live: ``s_t``, the observation after the step.
        chunk_start: ``s_c``, the observation the chunk was planned from.
        action: The executed action ``a_t``.

    Returns:
        The stale-world reward (see the module docstring for what each task reads).
    """
    spec = task_spec(task)
    check_stale_reward(task)
    world = np.asarray(spec.environment_index, dtype=np.intp)
    if spec.family == "metaworld":
        mixed = np.asarray(live, np.float64).copy()
        mixed[world] = np.asarray(chunk_start, np.float64)[world]
        reward, _ = env.unwrapped.evaluate_state(mixed, np.asarray(action, np.float32))
        return float(reward)
    base = env.unwrapped  # Jaco: the cube s[28:31] is the world, the fingers s[25:28] the robot
    return float(base.reward_for(np.asarray(chunk_start[28:31], np.float64),
                                 np.asarray(live[25:28], np.float64)))
