"""The chunk wrapper: the policy plans at the first of every ``k`` steps, each step a sample.

Notation as in :mod:`ndp_il.rl`: ``k`` control steps per chunk, ``j = 0 .. k - 1`` the
sub-step index, ``s_c`` the chunk-start observation, ``a_{t-1}`` / ``a_{t-2}`` the executed
actions before it (the rest action, zeros, at an episode's start), ``y0`` the DMP's start
(:meth:`ndp_il.envs.registry.DMPState.start` of ``s_c`` and those actions).

:class:`ChunkEnv` wraps a task's env (:func:`ndp_il.envs.registry.make_env`). Every control
step is its own step of the wrapper, so Stable-Baselines3 stores it as its own PPO sample
(its own action, log-probability, value and reward: the paper treats each of the ``k``
actions independently). Its observation is a dict (:data:`OBSERVATION_KEYS`):

- ``s``: ``s_c`` (normalised by VecNormalize: the network's input);
- ``start_state``, ``previous_action``, ``action_before``: ``s_c``, ``a_{t-1}``, ``a_{t-2}``
  raw (never normalised): what the DMP starts from, the robot's own state;
- ``substep``: ``j`` one-hot ``(k,)``.

With ``k = 1`` (PPO) ``s_c`` is every step's observation. A new chunk starts after ``k``
steps and at ``reset()``, whose observation is the first plan's (never the previous
episode's last one). The reward is the task's own (``stale_reward=False``) or the
stale-world reward (:mod:`ndp_il.rl.stale_reward`); success is the task's own rule on the
live ``is_success`` (:meth:`~ndp_il.envs.registry.TaskSpec.episode_success`), reported at
an episode's end in ``info["episode"]`` (``r``: the task's return, ``l``: length, ``s``:
success) with the stale training return ``info["training_return"]``.

Exact resume. Episode ``e`` of the env of rank ``r`` is reset with the seed
:func:`episode_seed` ``(seed, r, e)``, and :meth:`ChunkEnv.snapshot` records the episode and
its actions so far; :meth:`ChunkEnv.restore` resets with that seed and replays them (MuJoCo
is deterministic on one machine), so a resumed run continues the same episodes.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ndp_il.core.errors import NdpError
from ndp_il.core.seeding import MAX_SEED
from ndp_il.envs.registry import make_env, task_spec
from ndp_il.rl.stale_reward import check_stale_reward, stale_world_reward

OBSERVATION_KEYS: tuple[str, ...] = ("s", "start_state", "previous_action", "action_before",
                                     "substep")
"""The keys of :class:`ChunkEnv`'s observation (see the module docstring)."""
NORMALISED_KEYS: list[str] = ["s"]
"""The keys VecNormalize normalises (the DMP's start stays in raw units)."""


def episode_seed(seed: int, rank: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of the env of rank ``rank`` in a run of ``seed``."""
    state = np.random.SeedSequence([int(seed), int(rank), int(episode)]).generate_state(1)
    return int(state[0]) % (MAX_SEED + 1)


class ChunkEnv(gym.Wrapper):
    """A task's env seen in chunks of ``k`` steps (see the module docstring).

    Args:
        task: The task name.
        k: Control steps per chunk (1: PPO).
        stale_reward: Sub-step rewards read the chunk-start world (else the task's own).
        seed: The run's seed (episode seeds derive from it, the rank and the episode index).
        rank: This env's index in the vectorised env.
        **env_kwargs: Passed to :func:`~ndp_il.envs.registry.make_env` (``max_steps``).
    """

    def __init__(self, task: str, k: int, stale_reward: bool, seed: int, rank: int = 0,
                 **env_kwargs: Any) -> None:
        super().__init__(make_env(task, **env_kwargs))
        if stale_reward:
            check_stale_reward(task)
        self.task, self.k, self.stale_reward = task, int(k), bool(stale_reward)
        self.spec_ = task_spec(task)
        self.seed_, self.rank = int(seed), int(rank)
        obs_dim, act_dim = self.spec_.obs_dim, self.spec_.act_dim
        state = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        action = gym.spaces.Box(-np.inf, np.inf, (act_dim,), np.float32)
        self.observation_space = gym.spaces.Dict({
            "s": state, "start_state": state, "previous_action": action,
            "action_before": action,
            "substep": gym.spaces.Box(0.0, 1.0, (self.k,), np.float32)})
        self.action_space = self.env.action_space
        self.episode = -1
        self._reset_bookkeeping(np.zeros(obs_dim, np.float32))

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        """Start the next episode (seed ``seed`` re-bases the run's episode seeds).

        Returns:
            The observation of the first chunk (planned from this reset's ``s``) and info.
        """
        if seed is not None:
            self.seed_, self.episode = int(seed), -1
        self.episode += 1
        obs, info = self.env.reset(seed=episode_seed(self.seed_, self.rank, self.episode),
                                   options=options)
        self._reset_bookkeeping(np.asarray(obs, np.float32))
        return self.observation(), info

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        """One control step (sub-step ``j`` of the chunk); a new chunk starts after ``k``."""
        low, high = self.action_space.low, self.action_space.high
        executed = np.clip(np.asarray(action, np.float32), low, high)
        obs, task_reward, terminated, truncated, info = self.env.step(executed)
        obs = np.asarray(obs, np.float32)
        reward = float(task_reward)
        if self.stale_reward:
            reward = stale_world_reward(self.env, self.task, obs, self.chunk_start, executed)
        self.actions.append(executed)
        self.task_return += float(task_reward)
        self.training_return += reward
        self.successes.append(bool(info.get("is_success", False)))
        self.action_before, self.previous_action = self.previous_action, executed
        self.live = obs
        self.j += 1
        if self.j == self.k:
            self._start_chunk(obs)
        if terminated or truncated:
            info = dict(info)
            info["episode"] = {"r": self.task_return, "l": len(self.actions),
                               "s": self.spec_.episode_success(self.successes)}
            info["training_return"] = self.training_return
        return self.observation(), reward, bool(terminated), bool(truncated), info

    def observation(self) -> dict[str, np.ndarray]:
        """The current sample's observation dict (:data:`OBSERVATION_KEYS`)."""
        substep = np.zeros(self.k, np.float32)
        substep[self.j] = 1.0
        return {"s": self.chunk_start.copy(), "start_state": self.chunk_start.copy(),
                "previous_action": self.chunk_previous.copy(),
                "action_before": self.chunk_before.copy(), "substep": substep}

    # ------------------------------------------------------------------ exact resume
    def snapshot(self) -> dict[str, Any]:
        """What :meth:`restore` needs: the seed, the episode, its actions, the live ``s``."""
        return {"seed": self.seed_, "episode": self.episode,
                "actions": np.asarray(self.actions, np.float32), "live": self.live.copy()}

    def restore(self, snapshot: dict[str, Any]) -> dict[str, np.ndarray]:
        """Reset to the snapshot's episode and replay its actions; return the observation.

        Raises:
            NdpError: The replayed episode does not end where the snapshot's did.
        """
        self.seed_, self.episode = int(snapshot["seed"]), int(snapshot["episode"]) - 1
        self.reset()
        for action in snapshot["actions"]:
            self.step(action)
        if not np.array_equal(self.live, snapshot["live"]):
            raise NdpError("cannot resume exactly: replaying the checkpoint's episode gave "
                           "another state (is the simulation deterministic here?)")
        return self.observation()

    # ------------------------------------------------------------------ helpers
    def _reset_bookkeeping(self, obs: np.ndarray) -> None:
        rest = np.zeros(self.spec_.act_dim, np.float32)
        self.previous_action, self.action_before = rest, rest.copy()
        self.actions: list[np.ndarray] = []
        self.successes: list[bool] = []
        self.task_return = self.training_return = 0.0
        self.live = obs
        self._start_chunk(obs)

    def _start_chunk(self, obs: np.ndarray) -> None:
        self.j = 0
        self.chunk_start = obs.copy()
        self.chunk_previous = self.previous_action.copy()
        self.chunk_before = self.action_before.copy()
