"""Training a PPO expert: warm start, critic warm-up, PPO with checkpoints, selection, card.

Notation (as in the NDP paper): ``s`` observation, ``a`` action, ``r`` reward, ``R`` the
undiscounted episode return ``sum_t r_t``, success = the task predicate
``info["is_success"]`` (Jaco: at the last step; Meta-World: at any step, ``success_once``).

Training (:func:`train_expert`): Stable-Baselines3 PPO with the paper's settings
(:mod:`ndp_il.experts.ppo`). With ``warm_start="scripted"`` the actor is first
behaviour-cloned from the task's scripted controller (:mod:`ndp_il.experts.warm_start`:
DAgger, the observation statistics fitted on the demo observations and frozen, then
``log_std`` lowered to -2.5, std 0.08: with -1.5 the exploration noise alone made pick fail)
and PPO fine-tunes it for ``steps``. The first ``critic_warmup`` PPO steps (default 10
rollouts after a warm start) train the critic alone, the actor frozen
(:func:`~ndp_il.experts.ppo.set_actor_trainable`): with a random critic the first advantage
estimates are noise, and the first actor updates wrecked the cloned throw and soccer
policies.

Checkpoint selection (``select_every > 0``): PPO optimises the return of the noisy policy, and
fine-tuning can erode the precision of the deterministic one the expert runs (the cloned
throw: 0.99 -> 0.88 success in 40k steps even at a tenth of the paper's step size), so
the deterministic policy is validated every ``select_every`` rollouts on 50 seeded
episodes (seeds 50000 + i, disjoint from the test seeds) and the best is kept in ``best/``
(:func:`~ndp_il.experts.card.select_policy`).

The expert folder is described in :mod:`ndp_il.experts.card`. Checkpoints are written
atomically every ``checkpoint_every`` steps and at the end; ``resume=True`` continues from the
last one (``num_timesteps`` continues) until ``steps`` fine-tuning steps are done in total.
Each rollout appends a line to ``metrics.jsonl``; ``training.png``
(:func:`~ndp_il.experts.plots.plot_training`) is drawn at the end.
"""

from __future__ import annotations

import contextlib
import json
import os
import shlex
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ndp_il.core.atomic import FOLDER, atomic_output
from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.envs.registry import task_spec
from ndp_il.experts.card import (
    CHECKPOINT_FILES,
    evaluate_expert,
    expert_card,
    load_expert,
    save_checkpoint,
    select_policy,
    write_json,
)
from ndp_il.experts.config import ROLLOUT_STEPS, PPOConfig
from ndp_il.experts.plots import plot_training
from ndp_il.experts.ppo import make_venv, new_model, set_actor_trainable


def episode_success(task: str, info: dict[str, Any]) -> bool:
    """Whether a PPO training episode that ended with ``info`` succeeded.

    The training envs step inside SB3's vectorised loop, so only the last ``info`` is seen:
    Meta-World's ``success_once`` carries the any-step rule of
    :meth:`ndp_il.envs.registry.TaskSpec.episode_success` into it.
    """
    if task_spec(task).success_at_any_step:
        return bool(info.get("success_once", info.get("is_success", False)))
    return bool(info.get("is_success", False))


def _make_callbacks(task: str, out_dir: Path, total: int, start: int, checkpoint_every: int,
                    progress: bool, state: dict[str, Any], t0: float) -> Any:
    """The SB3 callback of one ``learn`` call: metrics, progress, checkpoints, selection."""
    from stable_baselines3.common.callbacks import BaseCallback

    class ExpertCallback(BaseCallback):
        """Rolling success/return logging, a tqdm progress bar and periodic checkpoints."""

        def __init__(self) -> None:
            super().__init__()
            self.success: deque[float] = deque(maxlen=100)
            self.returns: deque[float] = deque(maxlen=100)
            self.episodes = 0
            self.last_ckpt = start
            self.bar: Any = None
            self.rollouts = 0

        def _on_training_start(self) -> None:
            if progress:
                from ndp_il.core.progress import progress_bar

                self.bar = progress_bar(total=total, initial=start, desc=f"ppo {task}",
                                        unit="step", mininterval=5.0)

        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                if done:
                    self.episodes += 1
                    self.success.append(float(episode_success(task, info)))
                    if "episode" in info:
                        self.returns.append(float(info["episode"]["r"]))
            if self.bar is not None:
                self.bar.update(min(total, self.num_timesteps) - self.bar.n)
            if self.num_timesteps - self.last_ckpt >= checkpoint_every:
                self.last_ckpt = self.num_timesteps
                self._save()
            return True

        def _save(self) -> None:
            st = {**state, "wall_time_s": state["wall_time_s"] + time.time() - t0}
            save_checkpoint(self.model, self.model.get_env(), out_dir, st)

        def _on_rollout_end(self) -> None:
            self.rollouts += 1
            sel = state.get("selection")
            actor_trains = bool(self.model.policy.log_std.requires_grad)
            if sel and self.rollouts % sel["every"] == 0 and (actor_trains or not sel["history"]):
                # the policy that collected this rollout, before the update that follows it
                trained = self.num_timesteps - self.model.n_steps * self.model.n_envs
                select_policy(self.model, self.model.get_env(), task, out_dir, state, trained)
            row = {"timesteps": int(self.num_timesteps), "episodes": self.episodes,
                   "success_rate": float(np.mean(self.success)) if self.success else None,
                   "mean_return": float(np.mean(self.returns)) if self.returns else None,
                   "time_s": round(state["wall_time_s"] + time.time() - t0, 1)}
            with open(out_dir / "metrics.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
            if self.bar is not None and row["success_rate"] is not None:
                self.bar.set_postfix(success=f"{row['success_rate']:.2f}")

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    return ExpertCallback()


def train_expert(
    task: str,
    out_dir: str | os.PathLike,
    config: PPOConfig | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    command: str | None = None,
) -> dict[str, Any]:
    """Train (or continue training) a PPO expert for ``task`` into ``out_dir``.

    Args:
        task: One of :func:`ndp_il.envs.registry.task_names`.
        out_dir: Expert folder (created; see :mod:`ndp_il.experts.card` for its files).
        config: The run's options (:class:`~ndp_il.experts.config.PPOConfig`, checked when
            built; default: all defaults).
        resume: Continue from the checkpoint in ``out_dir`` (the warm start is not redone).
        overwrite: Replace a non-empty ``out_dir``: the new expert is trained in a temporary
            folder beside it and swapped in once complete, so a failed, interrupted or killed
            run leaves the old one as it was; without it (or ``resume``) an existing one is
            an error.
        progress: Show a tqdm progress bar.
        command: The command line recorded in the card (default: the equivalent CLI call).

    Returns:
        The card (also written to ``out_dir/card.json``).

    Raises:
        NdpError: Unknown task, bad arguments, or ``resume`` without a checkpoint / of another
            task.
    """
    task_spec(task)
    config = config or PPOConfig()
    final = Path(out_dir)
    with _run_folder(final, resume, overwrite) as out:
        torch.set_num_threads(1)
        torch.manual_seed(config.seed)
        np.random.seed(config.seed % 2**32)
        if command is None:  # the CLI call that repeats this run
            command = _default_command(task, config, resume, final)
        venv = make_venv(task, config.n_envs, config.seed)
        t0 = time.time()
        if resume:
            model, vecnorm, state = _resumed_run(out, venv, task, config, command)
        else:
            model, vecnorm, state = _new_run(out, venv, task, config, command, progress, t0)
        _run_ppo(model, task, out, config, progress, state, t0)
        _finish_run(model, vecnorm, task, out, state, t0)
        venv.close()
        card = _write_card(model, task, out, config, progress, state)
        plot_training(out)
        return card


def _run_folder(out: Path, resume: bool, overwrite: bool) -> Any:
    """The context that yields the folder to train in (a temporary one when replacing)."""
    replacing = not resume and out.exists() and any(out.iterdir())
    if replacing and not overwrite:
        raise OptionError(f"output {out} already exists (pass {param('resume', True)} to continue "
                          f"it or {param('overwrite', True)} to replace it)")
    # a replacement is built beside the old expert and swapped in only when complete
    # (atomic_output): a failure or a kill, even SIGKILL, leaves the old expert as it was
    return atomic_output(out, overwrite=True, kind=FOLDER) if replacing else \
        contextlib.nullcontext(out)


def _overrides(config: PPOConfig) -> dict[str, Any]:
    """The run's replacements of the paper's PPO hyper-parameters."""
    overrides: dict[str, Any] = {}
    if config.learning_rate is not None:
        overrides["learning_rate"] = config.learning_rate
    if config.target_kl is not None:
        overrides["target_kl"] = config.target_kl
    return overrides


def _default_command(task: str, config: PPOConfig, resume: bool, final: Path) -> str:
    """The ``ndp-il expert train`` command line that repeats this run."""
    c = config
    options: list[tuple[str, Any]] = [
        ("task", task), ("steps", c.steps), ("seed", c.seed), ("n-envs", c.n_envs),
        ("warm-start", c.warm_start)]
    if c.warm_start == "scripted" and not resume:
        options += [("warm-episodes", c.warm_episodes), ("warm-rounds", c.warm_rounds),
                    ("warm-noise", c.warm_noise), ("warm-epochs", c.warm_epochs),
                    ("warm-log-std", c.warm_log_std)]
    options += [("critic-warmup", c.critic_warmup), ("learning-rate", c.learning_rate),
                ("target-kl", c.target_kl)]
    if c.select_every:
        options += [("select-every", c.select_every),
                    ("select-episodes", c.select_episodes)]
    options.append(("out", shlex.quote(str(final))))
    command = "ndp-il expert train " + " ".join(
        f"--{name} {value}" for name, value in options if value is not None)
    command += " --resume" if resume else ""
    return command


def _resumed_run(out: Path, venv: Any, task: str, config: PPOConfig,
                 command: str) -> tuple[Any, Any, dict[str, Any]]:
    """``(model, vecnorm, state)`` loaded from the last checkpoint in ``out``."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    if not all((out / f).is_file() for f in CHECKPOINT_FILES):
        raise NdpError(f"cannot resume: no checkpoint (model.zip, vecnormalize.pkl) in "
                       f"{out}")
    state = json.loads((out / "state.json").read_text()) if (out / "state.json").is_file() \
        else {}
    if state.get("task", task) != task:
        raise NdpError(f"cannot resume: {out} holds a {state['task']!r} expert, not "
                       f"{task!r}")
    try:
        vecnorm = VecNormalize.load(str(out / "vecnormalize.pkl"), venv)
        model = PPO.load(str(out / "model.zip"), env=vecnorm, device="cpu")
    except Exception as exc:  # noqa: BLE001
        raise NdpError(f"cannot resume from {out}: {exc}") from None
    vecnorm.training = True
    state.setdefault("wall_time_s", 0.0)
    state.setdefault("warm_start", {"kind": config.warm_start})
    state["seed"] = state.get("seed", config.seed)
    state["commands"] = [*state.get("commands", []), command]
    return model, vecnorm, state


def _new_run(out: Path, venv: Any, task: str, config: PPOConfig, command: str, progress: bool,
             t0: float) -> tuple[Any, Any, dict[str, Any]]:
    """``(model, vecnorm, state)`` of a fresh run, warm-started and checkpointed in ``out``."""
    overrides = _overrides(config)
    model, vecnorm = new_model(venv, config.seed, config.n_envs, config.n_steps, overrides)
    selection = {"every": config.select_every, "episodes": config.select_episodes,
                 "seed": config.select_seed, "history": [], "best": None}
    state = {"task": task, "seed": config.seed, "n_envs": config.n_envs,
             "wall_time_s": 0.0, "hyperparameter_overrides": overrides,
             "selection": selection if config.select_every > 0 else None,
             "warm_start": {"kind": config.warm_start}, "commands": [command]}
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.jsonl").write_text("")
    if config.warm_start == "scripted":
        state["warm_start"] = _scripted_warm_start(model, vecnorm, task, config, progress, t0)
    save_checkpoint(model, vecnorm, out,
                    {**state, "wall_time_s": state["wall_time_s"] + time.time() - t0})
    return model, vecnorm, state


def _scripted_warm_start(model: Any, vecnorm: Any, task: str, config: PPOConfig,
                         progress: bool, t0: float) -> dict[str, Any]:
    """Behaviour-clone the actor from the scripted controller; the state's ``warm_start``."""
    from ndp_il.experts.warm_start import behaviour_clone

    log = print if progress else None
    warm_episodes = config.warm_episodes
    if warm_episodes is None:
        warm_episodes = task_spec(task).warm_episodes
    summary = behaviour_clone(model, vecnorm, task, episodes=warm_episodes,
                              rounds=config.warm_rounds, seed=config.seed + 100_000,
                              noise=config.warm_noise, epochs=config.warm_epochs,
                              log_std=config.warm_log_std, log=log)
    summary["time_s"] = round(time.time() - t0, 1)
    return {"kind": "scripted", **summary}


def _phases(state: dict[str, Any], config: PPOConfig) -> list[tuple[int, bool]]:
    """``(until step, actor trains)``: the critic warm-up, then PPO (recorded in ``state``)."""
    state["steps"] = int(config.steps)
    if "critic_warmup" not in state:
        scripted = state["warm_start"].get("kind") == "scripted"
        state["critic_warmup"] = int(config.critic_warmup if config.critic_warmup is not None
                                     else (10 * ROLLOUT_STEPS if scripted else 0))
    return [(min(config.steps, state["critic_warmup"]), False), (config.steps, True)]


def _run_ppo(model: Any, task: str, out: Path, config: PPOConfig, progress: bool,
             state: dict[str, Any], t0: float) -> None:
    """The critic warm-up and the PPO steps still to do, with logging and checkpoints."""
    for until, actor_trains in _phases(state, config):
        remaining = until - int(model.num_timesteps)
        if remaining <= 0:
            continue
        set_actor_trainable(model.policy, actor_trains)
        callback = _make_callbacks(task, out, config.steps, int(model.num_timesteps),
                                   config.checkpoint_every, progress, state, t0)
        model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=False)
    set_actor_trainable(model.policy, True)


def _finish_run(model: Any, vecnorm: Any, task: str, out: Path, state: dict[str, Any],
                t0: float) -> None:
    """Validate the final policy (with selection on) and write the last checkpoint."""
    if state.get("selection"):  # the policy after the last update
        select_policy(model, vecnorm, task, out, state, int(model.num_timesteps))
    state["wall_time_s"] = round(state["wall_time_s"] + time.time() - t0, 1)
    save_checkpoint(model, vecnorm, out, state)


def _write_card(model: Any, task: str, out: Path, config: PPOConfig, progress: bool,
                state: dict[str, Any]) -> dict[str, Any]:
    """Write ``card.json``, then the test evaluation of the selected policy into it."""
    card = expert_card(task, state, int(model.num_timesteps), config.n_envs)
    write_json(out / "card.json", card)
    if config.eval_episodes > 0:
        result = evaluate_expert(load_expert(out, task=task), task,
                                 episodes=config.eval_episodes, seed=config.eval_seed,
                                 progress=progress)
        summary = {k: v for k, v in result.items() if k != "per_episode"}
        card["evaluation"] = {**summary, "seed": config.eval_seed,
                              "seeds": f"{config.eval_seed} + i, i < {config.eval_episodes}"}
        write_json(out / "card.json", card)
    return card
