"""The one seeded episode loop and success-rate evaluation of a policy in a task.

Notation: observation ``s``, action ``a`` (float32, in ``[-1, 1]``), reward ``r``; episode
``i`` of an evaluation resets with seed ``seed + i``. Success is the task spec's predicate
(:meth:`ndp_il.envs.registry.TaskSpec.episode_success`). Expert evaluation, ``collect``, the
DAgger warm start and behaviour-cloning evaluation all run episodes through
:func:`run_episode`, so every policy is scored exactly like the experts; scored runs of many
seeds go through :func:`ndp_il.envs.runner.run_episodes`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import judge_success
from ndp_il.envs.sim_state import sim_state

ActFn = Callable[[np.ndarray], np.ndarray]
"""A policy as a function of the observation: ``a = act(s)`` (models build one with
``env_policy``; :class:`ndp_il.models.policy.Policy` is the trainable model)."""


@dataclass
class Episode:
    """The frames of one rolled-out episode: ``s_t``, ``a_t``, ``r_t`` and ``is_success``.

    ``images`` and ``sim_states`` (the MuJoCo state ``[qpos, qvel]`` at ``s_t``) are filled only
    when :func:`run_episode` is asked to record them; ``labels`` (the clean action behind each
    executed ``a_t``: DART's) only for a policy that gives them.
    """

    seed: int
    success_at_any_step: bool = False
    states: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    images: list[np.ndarray] = field(default_factory=list)
    sim_states: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)

    @property
    def success(self) -> bool:
        """Success at the last step (Jaco), or at any step (Meta-World)."""
        return judge_success(self.successes, self.success_at_any_step)

    @property
    def total_reward(self) -> float:
        """The return ``R`` (undiscounted sum of rewards)."""
        return float(sum(self.rewards))

    def __len__(self) -> int:
        return len(self.actions)


def run_episode(env, policy: ActFn, seed: int, *, success_at_any_step: bool,
                max_steps: int | None = None, stop_after_success: int | None = None,
                render: bool = False, record_sim_state: bool = False,
                label: Callable[[], np.ndarray] | None = None) -> Episode:
    """Run one episode of ``policy`` in ``env`` from ``reset(seed=seed)``.

    Args:
        env: A gymnasium env of the tasks registry.
        policy: Maps an observation to an action (reshaped to the action space, float32).
        seed: Reset seed.
        success_at_any_step: The task's success rule
            (:attr:`ndp_il.envs.registry.TaskSpec.success_at_any_step`).
        max_steps: At most this many steps (None: until the env ends the episode).
        stop_after_success: End the episode this many steps after the first success (None:
            run to the end).
        render: Also record ``env.render()`` frames (before each step).
        record_sim_state: Also record the simulator state ``[qpos, qvel]`` (before each step).
        label: Gives the clean action behind the action ``policy`` just returned (DART's
            label, computed with it: the expert is asked once per step); recorded as
            ``labels``.

    Raises:
        NdpError: If the policy returns a non-finite action.
    """
    obs, _ = env.reset(seed=seed)
    episode = Episode(seed=seed, success_at_any_step=success_at_any_step)
    first_success = None
    limit = math.inf if max_steps is None else max_steps
    step = 0
    while step < limit:
        if render:
            episode.images.append(env.render())
        action = np.asarray(policy(obs), dtype=np.float32).reshape(env.action_space.shape)
        if not np.isfinite(action).all():
            raise NdpError(f"the policy returned a non-finite action at step {step}")
        episode.states.append(np.array(obs, copy=True))
        if record_sim_state:
            episode.sim_states.append(sim_state(env))
        episode.actions.append(action)
        if label is not None:
            episode.labels.append(np.asarray(label(), dtype=np.float32).reshape(action.shape))
        obs, reward, terminated, truncated, info = env.step(action)
        episode.rewards.append(float(reward))
        episode.successes.append(bool(info.get("is_success", False)))
        if episode.successes[-1] and first_success is None:
            first_success = step
        step += 1
        if terminated or truncated:
            break
        if stop_after_success is not None and first_success is not None \
                and step - 1 - first_success >= stop_after_success:
            break
    return episode
