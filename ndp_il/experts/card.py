"""An expert's folder: its checkpoints, ``card.json``, the selected policy, loading, evaluation.

Notation (as in the NDP paper): ``s`` observation, ``a`` action, ``r`` reward, ``R`` the
undiscounted episode return ``sum_t r_t``, success = the task predicate
``info["is_success"]``. Episode success: Jaco (throw, pick) at the last step of the episode
(the predicate on the final state); Meta-World (push, soccer, faucet) at any step of the
episode (``info["success_once"]``, as Meta-World's own evaluation counts it).

Expert folder: ``model.zip`` (SB3 PPO), ``vecnormalize.pkl`` (the observation/return
statistics), ``best/`` (the selected policy, with selection on), ``card.json`` (task,
command, seed, steps, warm start, wall time, evaluation; :func:`expert_card`),
``metrics.jsonl`` (one line per rollout: timesteps, rolling success rate and return over the
last 100 training episodes) and ``state.json`` (bookkeeping for ``resume``). Checkpoints
(:func:`save_checkpoint`) are written atomically (temporary file, then ``os.replace``).

Checkpoint selection (:func:`select_policy`): the deterministic policy is validated on
seeded episodes (seeds 50000 + i, disjoint from the test seeds) and the best is kept in
``best/`` (SB3's ``EvalCallback`` idea); :func:`load_expert` loads it, and the card records
the history and the choice.

Loading (:func:`load_expert`) needs no environment: :class:`Expert` holds the policy and the
observation statistics and normalises ``s`` itself; :func:`evaluate_expert` runs it on
seeded episodes.
"""

from __future__ import annotations

import json
import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ndp_il.core.atomic import replace_file
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import task_names, task_spec
from ndp_il.experts.ppo import PPO_HYPERPARAMETERS

SHIPPED_DIR = Path(__file__).parent / "shipped"
"""Where the shipped experts live: ``SHIPPED_DIR / <task>``."""

CHECKPOINT_FILES = ("model.zip", "vecnormalize.pkl")
"""The files of a checkpoint (and of ``best/``)."""


# ------------------------------------------------------------------------------- inference
@dataclass
class Expert:
    """A loaded PPO expert: deterministic ``a = pi(normalise(s))``.

    Attributes:
        task: The task it was trained on.
        card: Its ``card.json``.
        policy: The SB3 ``ActorCriticPolicy`` (CPU, eval mode).
        obs_mean: Observation mean of the VecNormalize statistics.
        obs_var: Observation variance.
        clip_obs: Normalised observations are clipped to ``[-clip_obs, clip_obs]``.
        epsilon: Variance floor of the normalisation.
        path: The folder it came from.
    """

    task: str
    card: dict[str, Any]
    policy: Any
    obs_mean: np.ndarray
    obs_var: np.ndarray
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    path: Path = field(default_factory=Path)

    @classmethod
    def from_sb3(cls, task: str, card: dict[str, Any], policy: Any, vecnorm: Any,
                 path: Path | None = None) -> Expert:
        """An expert from an SB3 policy and its VecNormalize (observation statistics)."""
        return cls(task=task, card=card, policy=policy,
                   obs_mean=np.asarray(vecnorm.obs_rms.mean, np.float64),
                   obs_var=np.asarray(vecnorm.obs_rms.var, np.float64),
                   clip_obs=float(vecnorm.clip_obs), epsilon=float(vecnorm.epsilon),
                   path=path or Path())

    @property
    def obs_dim(self) -> int:
        """Length of ``s``."""
        return int(self.obs_mean.shape[0])

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """VecNormalize's ``clip((s - mean) / sqrt(var + eps), -clip, clip)``."""
        z = (np.asarray(obs, np.float64) - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action(s) for ``obs`` of shape ``(obs_dim,)`` or ``(n, obs_dim)``.

        Returns:
            float32 ``(act_dim,)`` or ``(n, act_dim)``, clipped to ``[-1, 1]``.

        Raises:
            NdpError: For an observation of the wrong length.
        """
        obs = np.asarray(obs)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.obs_dim:
            raise NdpError(f"expert {self.task!r} expects observations (n, {self.obs_dim}) or "
                           f"({self.obs_dim},), got {obs.shape}")
        single = obs.ndim == 1
        x = torch.as_tensor(self.normalise(obs.reshape(-1, self.obs_dim)))
        with torch.no_grad():
            actions = self.policy._predict(x, deterministic=True).cpu().numpy()
        actions = np.clip(actions, -1.0, 1.0).astype(np.float32)
        return actions[0] if single else actions


def resolve_expert_dir(task_or_dir: str | os.PathLike) -> Path:
    """A task name (a ``str``) -> its expert folder; a ``Path`` or any other name is a folder.

    A task's expert folder is its spec's :attr:`~ndp_il.envs.registry.TaskSpec.expert_dir`,
    by default the shipped one. A folder of the current directory named like a task is never
    taken for the task's expert (a grid holds ``pick/``): pass it as a ``Path`` (the CLI's
    ``--expert``) to load it.
    """
    if isinstance(task_or_dir, str) and task_or_dir in task_names():
        return task_spec(task_or_dir).expert_dir or SHIPPED_DIR / task_or_dir
    return Path(task_or_dir)


def load_expert(task_or_dir: str | os.PathLike, task: str | None = None) -> Expert:
    """Load an expert folder (or the shipped expert of a task name).

    The policy is ``best/`` (the selected checkpoint, see :func:`select_policy`) when the folder
    has one, else the folder's last checkpoint.

    Args:
        task_or_dir: A task name (loads ``ndp_il/experts/shipped/<task>``) or a folder.
        task: The task the caller needs (default: the name given, or the card's task).

    Returns:
        The :class:`Expert`.

    Raises:
        NdpError: Missing or corrupt folder, or an expert of another task.
    """
    from stable_baselines3 import PPO

    path = resolve_expert_dir(task_or_dir)
    if task is None and isinstance(task_or_dir, str) and task_or_dir in task_names():
        task = task_or_dir
    if task is not None:
        task_spec(task)
    if not path.is_dir():
        raise NdpError(f"no expert folder {path}" + (
            f" (no shipped expert for {task!r})" if path.parent == SHIPPED_DIR else ""))
    missing = [f for f in (*CHECKPOINT_FILES, "card.json") if not (path / f).is_file()]
    if missing:
        raise NdpError(f"{path} is not an expert folder: missing {', '.join(missing)}")
    try:
        card = json.loads((path / "card.json").read_text())
        card_task = card["task"]
    except (ValueError, KeyError, TypeError) as exc:
        raise NdpError(f"corrupt expert card {path / 'card.json'}: {exc}") from None
    if task is not None and card_task != task:
        raise NdpError(f"expert {path} is for task {card_task!r}, but {task!r} was requested")
    policy_dir = path / "best" if all((path / "best" / f).is_file()
                                      for f in CHECKPOINT_FILES) else path
    try:
        with open(policy_dir / "vecnormalize.pkl", "rb") as f:
            vecnorm = pickle.load(f)
        model = PPO.load(str(policy_dir / "model.zip"), device="cpu")
    except Exception as exc:  # noqa: BLE001
        raise NdpError(f"corrupt expert in {path}: {type(exc).__name__}: {exc}") from None
    policy = model.policy
    policy.set_training_mode(False)
    spec = task_spec(card_task)
    expert = Expert.from_sb3(card_task, card, policy, vecnorm, path)
    if expert.obs_mean.shape != (spec.obs_dim,):
        raise NdpError(f"expert {path} has observation size {expert.obs_mean.shape}, task "
                       f"{card_task!r} needs {spec.obs_dim}")
    return expert


def evaluate_expert(
    expert: Expert, task: str, episodes: int = 100, seed: int = 0, progress: bool = False,
    noise_scale: float = 1.0, workers: int = 1,
) -> dict[str, Any]:
    """Success rate and mean return of ``expert`` over seeded episodes.

    Episode ``i`` starts with ``reset(seed=seed + i)``; success as in the module docstring
    (Jaco: ``is_success`` at the end; Meta-World: ``success_once``).

    Args:
        expert: From :func:`load_expert`.
        task: The task to run (must be the expert's).
        episodes: Number of episodes.
        seed: Seed of episode 0.
        progress: Show a tqdm bar.
        noise_scale: Scale of the start-position noise (2: the robustness study's).
        workers: Processes (the per-episode results are the same for any count).

    Returns:
        ``{"success_rate", "mean_return", "episodes", "per_episode"}`` from
        :func:`ndp_il.envs.runner.evaluate_policy` (the one episode runner).

    Raises:
        NdpError: If ``task`` is not the expert's task, or ``episodes < 1``.
    """
    from ndp_il.envs.runner import evaluate_policy

    task_spec(task)
    if expert.task != task:
        raise NdpError(f"expert is for task {expert.task!r}, not {task!r}")
    return evaluate_policy(task, expert.act, episodes, seed, progress=progress,
                           noise_scale=noise_scale, workers=workers)


# ------------------------------------------------------------------------------- checkpoints
def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as indented JSON to ``path`` atomically."""
    replace_file(path, lambda p: p.write_text(json.dumps(data, indent=2) + "\n"))


def save_checkpoint(model: Any, vecnorm: Any, out_dir: Path, state: dict[str, Any]) -> None:
    """Write ``model.zip``, ``vecnormalize.pkl`` and ``state.json`` atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    replace_file(out_dir / "model.zip", lambda p: model.save(str(p)))
    replace_file(out_dir / "vecnormalize.pkl", lambda p: vecnorm.save(str(p)))
    write_json(out_dir / "state.json", {**state, "num_timesteps": int(model.num_timesteps)})


def select_policy(model: Any, vecnorm: Any, task: str, out_dir: Path, state: dict[str, Any],
                  timesteps: int) -> float:
    """Validate the current policy; keep it in ``out_dir / "best"`` if it is the best so far.

    The policy is run deterministically on ``state["selection"]["episodes"]`` validation
    episodes (seeds ``selection["seed"] + i``, disjoint from the card's test seeds); the policy
    with the highest success rate is kept (``best/model.zip``, ``best/vecnormalize.pkl``), the
    latest of equals (the one PPO trained longest).

    Args:
        model: The PPO model.
        vecnorm: Its VecNormalize (observation statistics).
        task: Task name.
        out_dir: Expert folder.
        state: Training state holding ``selection`` (updated in place: history and best).
        timesteps: PPO steps that trained this policy (validated once: a repeat returns the
            recorded rate).

    Returns:
        The validation success rate.
    """
    sel = state["selection"]
    if sel["history"] and sel["history"][-1][0] == int(timesteps):  # validated already
        return sel["history"][-1][1]
    expert = Expert.from_sb3(task, {}, model.policy, vecnorm)
    rate = evaluate_expert(expert, task, episodes=sel["episodes"], seed=sel["seed"])[
        "success_rate"]
    sel["history"].append([int(timesteps), rate])
    if sel.get("best") is None or rate >= sel["best"]["success_rate"]:
        best = out_dir / "best"
        best.mkdir(parents=True, exist_ok=True)
        replace_file(best / "model.zip", lambda p: model.save(str(p)))
        replace_file(best / "vecnormalize.pkl", lambda p: vecnorm.save(str(p)))
        sel["best"] = {"timesteps": int(timesteps), "success_rate": rate}
    return rate


# ------------------------------------------------------------------------------- the card
def expert_card(task: str, state: dict[str, Any], steps: int, n_envs: int) -> dict[str, Any]:
    """The ``card.json`` of a finished run from its training ``state`` (no evaluation yet).

    Args:
        task: Task name.
        state: The run's ``state.json`` content.
        steps: PPO steps done (``model.num_timesteps``).
        n_envs: Parallel environments of this run (used when ``state`` has none).
    """
    spec = task_spec(task)
    return {
        "task": task,
        "env_id": spec.env_id,
        "algorithm": "PPO (stable-baselines3)",
        "command": state["commands"][-1],
        "commands": state["commands"],
        "seed": state["seed"],
        "steps": int(steps),
        "n_envs": state.get("n_envs", n_envs),
        "warm_start": state["warm_start"],
        "critic_warmup_steps": state["critic_warmup"],
        "selection": state.get("selection"),
        "hyperparameters": {k: (list(v) if isinstance(v, tuple) else v) for k, v in
                            {**PPO_HYPERPARAMETERS, "target_kl": None,
                             **state.get("hyperparameter_overrides", {})}.items()},
        "wall_time_s": state["wall_time_s"],
        "success_definition": ("is_success at any step (success_once)"
                               if spec.success_at_any_step
                               else "is_success at the last step"),
    }
