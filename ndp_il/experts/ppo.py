"""PPO experts for the five robot tasks: training, checkpoints, loading and evaluation.

Notation (as in the NDP paper): ``s`` observation, ``a`` action, ``r`` reward, ``R`` the
undiscounted episode return ``sum_t r_t``, success = the task predicate
``info["is_success"]``. Episode success: Jaco (throw, pick) at the last step of the episode
(the predicate on the final state); Meta-World (push, soccer, faucet) at any step of the
episode (``info["success_once"]``, as Meta-World's own evaluation counts it).

Training (:func:`train_expert`): Stable-Baselines3 PPO with the paper's settings
(:data:`PPO_HYPERPARAMETERS`, from the ikostrikov PPO defaults), observation and return
normalisation (:class:`~stable_baselines3.common.vec_env.VecNormalize`), ``n_envs`` parallel
environments (``DummyVecEnv``; ``n_steps = 2048 // n_envs`` so that a rollout is 2048 steps).
With ``warm_start="scripted"`` the actor is first behaviour-cloned from the task's scripted
controller (:mod:`ndp_il.experts.warm_start`: DAgger, the observation statistics fitted on
the demo observations and frozen, then ``log_std`` lowered to -2.5, std 0.08: with -1.5 the
exploration noise alone made pick fail) and PPO fine-tunes it for ``steps``. The first
``critic_warmup`` PPO steps (default 10 rollouts after a warm start) train the critic alone,
the actor frozen (:func:`set_actor_trainable`): with a random critic the first advantage
estimates are noise, and the first actor updates wrecked the cloned throw and soccer
policies.

Checkpoint selection (``select_every > 0``): PPO optimises the return of the noisy policy, and
fine-tuning can erode the precision of the deterministic one the expert runs (the cloned
throw: 0.99 -> 0.88 success in 40k steps even at a tenth of the paper's step size), so
the deterministic policy is validated every ``select_every`` rollouts on 50 seeded
episodes (seeds 50000 + i, disjoint from the test seeds) and the best is kept in ``best/``
(SB3's ``EvalCallback`` idea); :func:`load_expert` loads it, and the card records the
history and the choice.

Expert folder: ``model.zip`` (SB3 PPO), ``vecnormalize.pkl`` (the observation/return
statistics), ``best/`` (the selected policy, with selection on), ``card.json`` (task,
command, seed, steps, warm start, wall time, evaluation), ``metrics.jsonl`` (one line per
rollout: timesteps, rolling success rate and return over the last 100 training episodes)
and ``state.json`` (bookkeeping for ``resume``). Checkpoints are written atomically
(temporary file, then ``os.replace``) every ``checkpoint_every`` steps and at the end;
``resume=True`` continues from the last one (``num_timesteps`` continues) until ``steps``
fine-tuning steps are done in total. ``training.png`` (:func:`plot_training`) shows the
training and validation success rates and the return.

Loading (:func:`load_expert`) needs no environment: :class:`Expert` holds the policy and the
observation statistics and normalises ``s`` itself.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import shlex
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ndp_il.core.atomic import FILE, FOLDER, atomic_output, replace_file
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import make_env, task_names, task_spec
from ndp_il.experts.config import ROLLOUT_STEPS, PPOConfig

SHIPPED_DIR = Path(__file__).parent / "shipped"
"""Where the shipped experts live: ``SHIPPED_DIR / <task>``."""


PPO_HYPERPARAMETERS: dict[str, Any] = {
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "n_minibatches": 32,
    "n_epochs": 10,
    "clip_range": 0.1,
    "batch": ROLLOUT_STEPS,
    "adam_eps": 1e-5,
    "hidden": (100, 100),
    "activation": "tanh",
    "normalize_obs": True,
    "normalize_reward": True,
}
"""The paper's PPO settings (section A). ``batch`` = ``n_steps * n_envs`` (steps per update),
split into ``n_minibatches`` minibatches (SB3's ``batch_size`` = 2048 / 32 = 64);
``hidden``/``activation``: the separate policy and value MLPs."""

CHECKPOINT_FILES = ("model.zip", "vecnormalize.pkl")


def ppo_kwargs(n_envs: int = 2, n_steps: int | None = None,
               overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Keyword arguments of ``stable_baselines3.PPO`` for :data:`PPO_HYPERPARAMETERS`.

    Args:
        n_envs: Parallel environments.
        n_steps: Steps per env per rollout (default ``2048 // n_envs``; smaller for tests).
        overrides: Replacements of :data:`PPO_HYPERPARAMETERS` entries, plus ``target_kl``
            (SB3's early stop of an update's epochs once the approximate KL divergence from
            the rollout policy exceeds 1.5 ``target_kl``; None, the paper's setting, is off).

    Returns:
        The PPO constructor keywords (no ``policy``/``env``).
    """
    overrides = dict(overrides or {})
    target_kl = overrides.pop("target_kl", None)
    unknown = set(overrides) - set(PPO_HYPERPARAMETERS)
    if unknown:
        raise NdpError(f"unknown PPO hyper-parameters {sorted(unknown)}")
    hp = {**PPO_HYPERPARAMETERS, **overrides}
    if n_steps is None:
        n_steps = hp["batch"] // n_envs
    batch = n_steps * n_envs
    act = {"tanh": nn.Tanh, "relu": nn.ReLU}[hp["activation"]]
    return {
        "learning_rate": hp["learning_rate"],
        "n_steps": n_steps,
        "batch_size": max(1, batch // hp["n_minibatches"]),
        "n_epochs": hp["n_epochs"],
        "gamma": hp["gamma"],
        "gae_lambda": hp["gae_lambda"],
        "clip_range": hp["clip_range"],
        "ent_coef": hp["ent_coef"],
        "vf_coef": hp["vf_coef"],
        "max_grad_norm": hp["max_grad_norm"],
        "target_kl": target_kl,
        "policy_kwargs": {
            "net_arch": {"pi": list(hp["hidden"]), "vf": list(hp["hidden"])},
            "activation_fn": act,
            "optimizer_kwargs": {"eps": hp["adam_eps"]},
        },
    }


def episode_success(task: str, info: dict[str, Any]) -> bool:
    """Whether a PPO training episode that ended with ``info`` succeeded.

    The training envs step inside SB3's vectorised loop, so only the last ``info`` is seen:
    Meta-World's ``success_once`` carries the any-step rule of
    :meth:`ndp_il.envs.registry.TaskSpec.episode_success` into it.
    """
    if task_spec(task).success_at_any_step:
        return bool(info.get("success_once", info.get("is_success", False)))
    return bool(info.get("is_success", False))


# ------------------------------------------------------------------------------- checkpoints
def _write_json(path: Path, data: dict[str, Any]) -> None:
    replace_file(path, lambda p: p.write_text(json.dumps(data, indent=2) + "\n"))


def save_checkpoint(model: Any, vecnorm: Any, out_dir: Path, state: dict[str, Any]) -> None:
    """Write ``model.zip``, ``vecnormalize.pkl`` and ``state.json`` atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    replace_file(out_dir / "model.zip", lambda p: model.save(str(p)))
    replace_file(out_dir / "vecnormalize.pkl", lambda p: vecnorm.save(str(p)))
    _write_json(out_dir / "state.json", {**state, "num_timesteps": int(model.num_timesteps)})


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


def _make_callbacks(task: str, out_dir: Path, total: int, start: int, checkpoint_every: int,
                    progress: bool, state: dict[str, Any], t0: float) -> Any:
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
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total, initial=start, desc=f"ppo {task}", unit="step",
                                mininterval=5.0)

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


def set_actor_trainable(policy: Any, trainable: bool) -> None:
    """Freeze or unfreeze the actor (policy MLP, action head, ``log_std``) of an SB3 policy.

    Frozen parameters get no gradient, so PPO's optimiser leaves them unchanged while the
    critic (value MLP and head) trains.
    """
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters(),
              policy.log_std]
    for param in params:
        param.requires_grad_(trainable)


def _make_venv(task: str, n_envs: int, seed: int) -> Any:
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    def factory(rank: int) -> Any:
        return lambda: Monitor(make_env(task, seed=seed + 7919 * rank),
                               info_keywords=())

    venv = DummyVecEnv([factory(i) for i in range(n_envs)])
    venv.seed(seed)
    return venv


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
        out_dir: Expert folder (created; see the module docstring for its files).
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
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    spec = task_spec(task)
    config = config or PPOConfig()
    out = Path(out_dir)
    overrides: dict[str, Any] = {}
    if config.learning_rate is not None:
        overrides["learning_rate"] = config.learning_rate
    if config.target_kl is not None:
        overrides["target_kl"] = config.target_kl
    replacing = not resume and out.exists() and any(out.iterdir())
    if replacing and not overwrite:
        raise NdpError(f"output {out} already exists (pass --resume to continue it or "
                       f"--overwrite to replace it)")
    final = out
    # a replacement is built beside the old expert and swapped in only when complete
    # (atomic_output): a failure or a kill, even SIGKILL, leaves the old expert as it was
    build = atomic_output(final, overwrite=True, kind=FOLDER) if replacing else \
        contextlib.nullcontext(final)
    with build as out:
        torch.set_num_threads(1)
        torch.manual_seed(config.seed)
        np.random.seed(config.seed % 2**32)
        if command is None:  # the CLI call that repeats this run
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
        venv = _make_venv(task, config.n_envs, config.seed)
        t0 = time.time()
        if resume:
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
        else:
            vecnorm = VecNormalize(venv, norm_obs=True, norm_reward=True,
                                   gamma=PPO_HYPERPARAMETERS["gamma"])
            model = PPO("MlpPolicy", vecnorm, seed=config.seed, device="cpu", verbose=0,
                        **ppo_kwargs(config.n_envs, config.n_steps, overrides))
            selection = {"every": config.select_every, "episodes": config.select_episodes,
                         "seed": config.select_seed, "history": [], "best": None}
            state = {"task": task, "seed": config.seed, "n_envs": config.n_envs,
                     "wall_time_s": 0.0, "hyperparameter_overrides": overrides,
                     "selection": selection if config.select_every > 0 else None,
                     "warm_start": {"kind": config.warm_start}, "commands": [command]}
            out.mkdir(parents=True, exist_ok=True)
            (out / "metrics.jsonl").write_text("")
            if config.warm_start == "scripted":
                from ndp_il.experts.warm_start import behaviour_clone

                log = print if progress else None
                warm_episodes = config.warm_episodes
                if warm_episodes is None:
                    warm_episodes = spec.warm_episodes
                summary = behaviour_clone(model, vecnorm, task, episodes=warm_episodes,
                                          rounds=config.warm_rounds, seed=config.seed + 100_000,
                                          noise=config.warm_noise, epochs=config.warm_epochs,
                                          log_std=config.warm_log_std, log=log)
                summary["time_s"] = round(time.time() - t0, 1)
                state["warm_start"] = {"kind": "scripted", **summary}
            save_checkpoint(model, vecnorm, out,
                            {**state, "wall_time_s": state["wall_time_s"] + time.time() - t0})
        state["steps"] = int(config.steps)
        if "critic_warmup" not in state:
            scripted = state["warm_start"].get("kind") == "scripted"
            state["critic_warmup"] = int(config.critic_warmup if config.critic_warmup is not None
                                         else (10 * ROLLOUT_STEPS if scripted else 0))
        phases = [(min(config.steps, state["critic_warmup"]), False), (config.steps, True)]
        for until, actor_trains in phases:
            remaining = until - int(model.num_timesteps)
            if remaining <= 0:
                continue
            set_actor_trainable(model.policy, actor_trains)
            callback = _make_callbacks(task, out, config.steps, int(model.num_timesteps),
                                       config.checkpoint_every, progress, state, t0)
            model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=False)
        set_actor_trainable(model.policy, True)
        if state.get("selection"):  # the policy after the last update
            select_policy(model, vecnorm, task, out, state, int(model.num_timesteps))
        state["wall_time_s"] = round(state["wall_time_s"] + time.time() - t0, 1)
        save_checkpoint(model, vecnorm, out, state)
        venv.close()
        card = {
            "task": task,
            "env_id": spec.env_id,
            "algorithm": "PPO (stable-baselines3)",
            "command": state["commands"][-1],
            "commands": state["commands"],
            "seed": state["seed"],
            "steps": int(model.num_timesteps),
            "n_envs": state.get("n_envs", config.n_envs),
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
        _write_json(out / "card.json", card)
        if config.eval_episodes > 0:
            result = evaluate_expert(load_expert(out, task=task), task,
                                     episodes=config.eval_episodes, seed=config.eval_seed,
                                     progress=progress)
            summary = {k: v for k, v in result.items() if k != "per_episode"}
            card["evaluation"] = {**summary, "seed": config.eval_seed,
                                  "seeds": f"{config.eval_seed} + i, i < {config.eval_episodes}"}
            _write_json(out / "card.json", card)
        plot_training(out)
        return card


def plot_training(expert_dir: str | os.PathLike, out: str | os.PathLike | None = None, *,
                  overwrite: bool = False) -> Path:
    """PNG of an expert's training: rolling success and return, validation, the choice.

    Left: the success rate of the last 100 training episodes (the noisy policy) per rollout,
    the validation success of the deterministic policy (checkpoint selection), the end of the
    critic warm-up and the selected policy. Right: the mean training return.

    Args:
        expert_dir: An expert folder (with ``metrics.jsonl`` and ``card.json``).
        out: The PNG path (default ``expert_dir/training.png``, redrawn in place); refused
            if it exists unless ``overwrite``, and never inside ``expert_dir``.
        overwrite: Replace an existing ``out``.

    Returns:
        The path written.

    Raises:
        NdpError: If the folder has no ``metrics.jsonl``/``card.json``.
    """
    from matplotlib.figure import Figure

    folder = Path(expert_dir)
    if not (folder / "metrics.jsonl").is_file() or not (folder / "card.json").is_file():
        raise NdpError(f"{folder} has no metrics.jsonl and card.json to plot")
    card = json.loads((folder / "card.json").read_text())
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()
            if line.strip()]
    fig = Figure(figsize=(10, 3.8))
    ax_s, ax_r = fig.subplots(1, 2)
    points = [(r["timesteps"], r["success_rate"]) for r in rows if r["success_rate"] is not None]
    if points:
        ax_s.plot(*zip(*points, strict=True), label="training (noisy policy, last 100 eps)")
    sel = card.get("selection") or {}
    if sel.get("history"):
        ax_s.plot(*zip(*sel["history"], strict=True), "o-",
                  label=f"validation (deterministic, {sel['episodes']} eps)")
        if sel.get("best"):
            ax_s.plot([sel["best"]["timesteps"]], [sel["best"]["success_rate"]], "*",
                      markersize=16, label="selected")
    if card.get("critic_warmup_steps"):
        ax_s.axvline(card["critic_warmup_steps"], color="gray", linestyle="--",
                     label="end of critic warm-up")
    test = (card.get("evaluation") or {}).get("success_rate")
    title = f"{card.get('task', '?')} expert" + (f": test success {test:.2f}" if test is not None
                                                 else "")
    ax_s.set(xlabel="PPO steps", ylabel="success rate", ylim=(-0.02, 1.02), title=title)
    ax_s.legend(fontsize=7, loc="lower left")
    returns = [(r["timesteps"], r["mean_return"]) for r in rows if r["mean_return"] is not None]
    if returns:
        ax_r.plot(*zip(*returns, strict=True))
    ax_r.set(xlabel="PPO steps", ylabel="mean episode return", title="training return")
    fig.tight_layout()
    if out is None:  # the expert's own picture, redrawn in place
        path = folder / "training.png"
        replace_file(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
        return path
    with atomic_output(out, overwrite=overwrite, kind=FILE, inputs=[folder]) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    return Path(out)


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
    noise_scale: float = 1.0,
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

    Returns:
        ``{"success_rate", "mean_return", "episodes", "per_episode"}`` from
        :func:`ndp_il.envs.rollout.evaluate_policy` (the one episode loop).

    Raises:
        NdpError: If ``task`` is not the expert's task, or ``episodes < 1``.
    """
    from ndp_il.envs.rollout import evaluate_policy

    task_spec(task)
    if expert.task != task:
        raise NdpError(f"expert is for task {expert.task!r}, not {task!r}")
    result = evaluate_policy(task, expert.act, episodes, seed, progress=progress,
                             noise_scale=noise_scale)
    return result
