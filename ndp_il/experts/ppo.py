"""The paper's PPO settings and the Stable-Baselines3 model built from them.

Notation (as in the NDP paper): ``s`` observation, ``a`` action, ``r`` reward, ``R`` the
undiscounted episode return ``sum_t r_t``, success = the task predicate
``info["is_success"]``.

Stable-Baselines3 PPO with the paper's settings (:data:`PPO_HYPERPARAMETERS`, from the
ikostrikov PPO defaults; :func:`ppo_kwargs`), observation and return normalisation
(:class:`~stable_baselines3.common.vec_env.VecNormalize`), ``n_envs`` parallel environments
(``DummyVecEnv``, :func:`make_venv`; ``n_steps = 2048 // n_envs`` so that a rollout is 2048
steps); :func:`new_model` builds the two. :func:`set_actor_trainable` freezes the actor while
the critic warms up (:mod:`ndp_il.experts.training`).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import make_env
from ndp_il.experts.config import ROLLOUT_STEPS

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


def set_actor_trainable(policy: Any, trainable: bool) -> None:
    """Freeze or unfreeze the actor (policy MLP, action head, ``log_std``) of an SB3 policy.

    Frozen parameters get no gradient, so PPO's optimiser leaves them unchanged while the
    critic (value MLP and head) trains.
    """
    params = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters(),
              policy.log_std]
    for param in params:
        param.requires_grad_(trainable)


def make_venv(task: str, n_envs: int, seed: int) -> Any:
    """``n_envs`` monitored training envs of ``task`` (env ``i`` seeded ``seed + 7919 i``)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    def factory(rank: int) -> Any:
        return lambda: Monitor(make_env(task, seed=seed + 7919 * rank),
                               info_keywords=())

    venv = DummyVecEnv([factory(i) for i in range(n_envs)])
    venv.seed(seed)
    return venv


def new_model(venv: Any, seed: int, n_envs: int, n_steps: int | None,
              overrides: dict[str, Any]) -> tuple[Any, Any]:
    """``(model, vecnorm)``: a fresh SB3 PPO (CPU) on ``venv`` wrapped in VecNormalize."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    vecnorm = VecNormalize(venv, norm_obs=True, norm_reward=True,
                           gamma=PPO_HYPERPARAMETERS["gamma"])
    model = PPO("MlpPolicy", vecnorm, seed=seed, device="cpu", verbose=0,
                **ppo_kwargs(n_envs, n_steps, overrides))
    return model, vecnorm
