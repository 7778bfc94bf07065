"""An RL run's policy acting in a task: validation in training, ``ndp-il eval``, ``collect``.

Notation as in :mod:`ndp_il.rl`: ``s`` the raw observation, ``s_c`` the chunk-start one,
``a_{t-1}`` / ``a_{t-2}`` the executed actions before it, ``j`` the sub-step, ``k`` sub-steps
per chunk, ``mu_j`` sub-step ``j``'s Gaussian mean; ``z(s) = clip((s - mean) / sqrt(var +
eps), -clip, clip)`` VecNormalize's observation normalisation with the run's statistics.

:class:`ChunkActor` is the deterministic policy (``a_j = clip(mu_j)``, the Gaussian's mean)
of a :class:`~ndp_il.rl.policies.ChunkPolicy` on a plain task env, the chunk bookkeeping of
:class:`~ndp_il.rl.chunk_env.ChunkEnv` done by the actor itself: at ``j = 0`` it reads
``s_c = s``, plans ``mu_0 .. mu_{k-1}`` from ``z(s_c)`` and the raw ``(s_c, a_{t-1},
a_{t-2})``, and executes them one per step; ``reset()`` starts an episode (rest actions,
``j = 0``). The statistics are a frozen copy: acting never updates them.

:class:`RLSource` names a run folder (``settings.json`` + ``checkpoint/``) as a
:class:`~ndp_il.envs.runner.PolicySource`, so the one episode runner scores it
(:func:`ndp_il.evaluation.rl_runs.evaluate_rl_run`, what ``ndp-il eval --checkpoint RUN``
calls) and ``ndp-il collect
--expert RUN`` rolls it out, in any number of worker processes, each loading it once.

Seed blocks. Training episode ``e`` of env ``r`` resets with
:func:`~ndp_il.rl.chunk_env.episode_seed` ``(seed, r, e)`` (hashed over ``[0, 2^31)``); the
periodic validation of ``rl train`` uses seeds :data:`VALIDATION_SEED` ``+ i`` and the final
evaluation (``ndp-il eval``) :data:`~ndp_il.evaluation.robots.DEFAULT_EVAL_SEED` ``+ i``.
:func:`check_training_seeds` computes every training episode's seed from the checkpoint and
refuses an evaluation block that contains one, so the check is exact, not a range test.
"""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ndp_il.core.errors import NdpError, param
from ndp_il.envs.runner import ActingPolicy

VALIDATION_SEED = 2_000_000
"""Seed of validation episode 0 (``rl train``'s periodic evaluation): disjoint from the final
evaluation's block (1,000,000 + i, ``ndp-il eval``'s default) for up to a million episodes."""
SETTINGS_FILE = "settings.json"
CHECKPOINT = "checkpoint"

_LOADED: dict[tuple[str, str], tuple[Any, Any, dict]] = {}  # (folder, device) -> loaded


@dataclass(frozen=True)
class Normaliser:
    """VecNormalize's ``z(s)`` of the network's input, with frozen statistics."""

    mean: np.ndarray
    var: np.ndarray
    clip: float
    epsilon: float

    @classmethod
    def of(cls, vecnorm: Any, key: str = "s") -> Normaliser:
        """A frozen copy of ``vecnorm``'s statistics of observation key ``key``."""
        rms = vecnorm.obs_rms[key] if isinstance(vecnorm.obs_rms, dict) else vecnorm.obs_rms
        return cls(np.array(rms.mean, np.float64, copy=True),
                   np.array(rms.var, np.float64, copy=True),
                   float(vecnorm.clip_obs), float(vecnorm.epsilon))

    def __call__(self, s: np.ndarray) -> np.ndarray:  # noqa: D102 - the class's
        z = (np.asarray(s, np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)


class ChunkActor:
    """The deterministic chunk policy on a plain env (module docstring).

    Args:
        policy: A :class:`~ndp_il.rl.policies.ChunkPolicy` (its ``k`` and ``sub_step_means``).
        normaliser: The frozen ``z``.
        low: The action space's lower bounds (executed actions are clipped to them).
        high: Its upper bounds.
    """

    def __init__(self, policy: Any, normaliser: Normaliser, low: np.ndarray,
                 high: np.ndarray) -> None:
        self.policy, self.z = policy, normaliser
        self.k = int(policy.k)
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.reset()

    def reset(self) -> None:
        """Start an episode: rest actions before it, a new chunk at the next step."""
        self.previous = np.zeros(self.low.shape, np.float32)
        self.before = self.previous.copy()
        self.j, self.means = 0, None

    def _plan(self, s: np.ndarray) -> np.ndarray:
        import torch

        obs = {"s": self.z(s)[None], "start_state": s[None],
               "previous_action": self.previous[None], "action_before": self.before[None]}
        with torch.no_grad():
            tensors = {key: torch.as_tensor(value, device=self.policy.device)
                       for key, value in obs.items()}
            return self.policy.sub_step_means(tensors)[0].cpu().numpy()

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """``a_j`` for the step at ``s`` (a new plan from ``s`` when ``j = 0``)."""
        if self.j == 0:
            self.means = self._plan(np.asarray(s, np.float32))
        action = np.clip(self.means[self.j].astype(np.float32), self.low, self.high)
        self.before, self.previous = self.previous, action
        self.j = (self.j + 1) % self.k
        return action


def is_rl_run(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` is an ``rl train`` run with a checkpoint (reads JSON only)."""
    folder = Path(folder)
    path = folder / SETTINGS_FILE
    if not path.is_file() or not (folder / CHECKPOINT / "model.zip").is_file():
        return False
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(record, dict) and isinstance(record.get("settings"), dict) \
        and "algo" in record["settings"] and "k" in record["settings"]


def run_record(folder: str | os.PathLike) -> dict[str, Any]:
    """``settings.json`` of an RL run, or one line saying ``folder`` is not one.

    Raises:
        NdpError: Not an ``rl train`` run with a checkpoint.
    """
    if not is_rl_run(folder):
        raise NdpError(f"{folder} is not an ndp-il rl train run (no {SETTINGS_FILE} with its "
                       f"settings and {CHECKPOINT}/model.zip)")
    return json.loads((Path(folder) / SETTINGS_FILE).read_text())


def load_rl_policy(folder: str | os.PathLike, device: str = "cpu") -> tuple[Any, Normaliser,
                                                                           dict]:
    """The run's :class:`~ndp_il.rl.policies.ChunkPolicy` (eval mode), ``z`` and record.

    Loaded once per process and folder.

    Raises:
        NdpError: Not an RL run, or an unreadable checkpoint.
    """
    key = (os.path.realpath(folder), str(device))
    if key not in _LOADED:
        from stable_baselines3 import PPO

        import ndp_il.rl.policies  # noqa: F401 - the class the checkpoint names

        record = run_record(folder)
        checkpoint = Path(folder) / CHECKPOINT
        try:
            model = PPO.load(checkpoint / "model.zip", device=device)
            with open(checkpoint / "vecnormalize.pkl", "rb") as f:
                vecnorm = pickle.load(f)  # noqa: S301 - an ndp-il run's own file
        except Exception as err:  # noqa: BLE001 - any unreadable checkpoint is one refusal
            raise NdpError(f"cannot load the RL checkpoint {checkpoint}: "
                           f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
                           ) from None
        model.policy.set_training_mode(False)
        _LOADED[key] = (model.policy, Normaliser.of(vecnorm), record)
    return _LOADED[key]


@dataclass(frozen=True)
class RLSource:
    """An RL run's deterministic policy as a :class:`~ndp_il.envs.runner.PolicySource`.

    Attributes:
        folder: The run folder.
        task: Its task.
        device: Torch device of the policy.
        camera: Always None (a state policy).
    """

    folder: str
    task: str
    device: str = "cpu"
    camera: str | None = None

    def check(self) -> None:
        """Load the run here and refuse (one line) one of another task."""
        record = load_rl_policy(self.folder, self.device)[2]
        trained = record["settings"]["task"]
        if trained != self.task:
            raise NdpError(f"{self.folder} is an RL run on {trained}, not on {self.task}")

    def build(self, env) -> ActingPolicy:
        """The :class:`ChunkActor` of the run on ``env``."""
        policy, normaliser, _ = load_rl_policy(self.folder, self.device)
        actor = ChunkActor(policy, normaliser, env.action_space.low, env.action_space.high)
        return ActingPolicy(actor, actor.reset)


def training_seeds(folder: str | os.PathLike) -> set[int]:
    """Every reset seed the run's training episodes used so far (from its checkpoint)."""
    from ndp_il.rl.chunk_env import episode_seed

    with open(Path(folder) / CHECKPOINT / "state.pkl", "rb") as f:
        state = pickle.load(f)  # noqa: S301 - an ndp-il run's own file
    seeds: set[int] = set()
    for rank, snapshot in enumerate(state["envs"]):
        base = int(snapshot["seed"])
        seeds.update(episode_seed(base, rank, e) for e in range(int(snapshot["episode"]) + 1))
    return seeds


def check_training_seeds(folder: str | os.PathLike, seed: int, episodes: int) -> None:
    """Refuse evaluation seeds ``[seed, seed + episodes)`` that a training episode used.

    Raises:
        NdpError: One line naming the first such seed.
    """
    used = sorted(s for s in training_seeds(folder) if seed <= s < seed + episodes)
    if used:
        raise NdpError(f"evaluation seed {used[0]} was a training episode's reset seed of "
                       f"{folder}; choose another {param('seed')}")


@dataclass
class _TrainingSource:
    """The policy being trained, in this process (``rl train``'s validation, one worker)."""

    task: str
    policy: Any
    normaliser: Normaliser
    camera: str | None = None

    def build(self, env) -> ActingPolicy:  # noqa: D102 - the protocol's
        actor = ChunkActor(self.policy, self.normaliser, env.action_space.low,
                           env.action_space.high)
        return ActingPolicy(actor, actor.reset)


def validate(policy: Any, vecnorm: Any, task: str, episodes: int,
             seed: int = VALIDATION_SEED, max_steps: int | None = None) -> dict[str, float]:
    """The deterministic policy on validation episodes ``seed + i``, statistics frozen.

    Runs in this process through the one episode runner; the RNG states of torch, NumPy and
    Python are put back afterwards, so validating never changes what training does next.

    Returns:
        ``{"success_rate", "mean_return", "episodes", "steps"}`` (``steps``: the control
        steps the episodes took, every sub-step one).
    """
    import random

    import torch

    from ndp_il.envs.runner import RunOptions, run_episodes

    states = (torch.get_rng_state(), np.random.get_state(), random.getstate())
    training = policy.training
    policy.set_training_mode(False)
    try:
        results = run_episodes(_TrainingSource(task, policy, Normaliser.of(vecnorm)),
                               [seed + i for i in range(episodes)], workers=1,
                               options=RunOptions(max_steps=max_steps))
    finally:
        policy.set_training_mode(training)
        torch.set_rng_state(states[0])
        np.random.set_state(states[1])
        random.setstate(states[2])
    return {"success_rate": float(np.mean([r["success"] for r in results])),
            "mean_return": float(np.mean([r["return"] for r in results])),
            "episodes": len(results), "steps": int(sum(r["steps"] for r in results))}
