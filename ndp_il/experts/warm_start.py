"""Warm start of a PPO expert: behaviour cloning of the actor's mean from scripted demos.

Notation (as in the NDP paper): ``s`` observation, ``a`` action, ``pi(s)`` the mean of the PPO
actor's Gaussian, ``a*(s)`` the scripted controller's action in state ``s``, success =
``info["is_success"]`` (Jaco: at the end; Meta-World: ``info["success_once"]``).

Procedure (:func:`behaviour_clone`), a DAgger loop with the scripted controllers as the
teacher:

1. Round 0 runs the script itself with Gaussian action noise (std ``noise``; DART) and records
   ``(s, a*(s))``; the labels are the clean script actions, clipped to ``[-1, 1]``.
2. The observation statistics of the expert's :class:`~stable_baselines3.common.vec_env.
   VecNormalize` are set to the mean and variance of all recorded ``s``; the actor (policy MLP
   + action head) is fitted to ``a*`` by mean squared error on the normalised ``s``.
3. Each further round runs the current ``pi`` (deterministic) and labels the visited states
   with the script, aggregates them and refits (statistics and actor); a last rollout
   measures the last fit. The fit whose rollout succeeded most often is kept (BC fits of
   these tasks vary a lot from round to round).

The script is called once per step of every rollout (also when its action is not executed),
since the Jaco scripts keep per-episode memory (``env.script_memory``) keyed on the step
count. After the fit, the actor's ``log_std`` is set to ``log_std`` (default -2.5, std 0.08),
so that PPO's exploration noise does not wreck the cloned behaviour at once, and the
observation statistics are frozen (:class:`FrozenRunningMeanStd`): PPO's rollouts no longer
move them, since a shifted normalisation breaks the cloned actor.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.running_mean_std import RunningMeanStd
from torch import nn

from ndp_il.envs.registry import Teacher, make_env, scripted_teacher, task_spec
from ndp_il.envs.rollout import run_episode


class FrozenRunningMeanStd(RunningMeanStd):
    """Observation statistics that ``VecNormalize`` no longer updates (fitted on the demos).

    Without this, PPO's noisy rollouts shift the normalisation under the cloned actor and
    its behaviour breaks within a few updates.
    """

    def update(self, arr: np.ndarray) -> None:
        """Ignore new data."""


def collect_labelled(
    task: str,
    teacher: Teacher,
    episodes: int,
    seed: int,
    actor: Callable[[np.ndarray], np.ndarray] | None = None,
    noise: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Roll out the script (``actor=None``) or ``actor`` and label every state with the script.

    Args:
        task: Task name.
        teacher: From :func:`scripted_teacher`.
        episodes: Number of episodes (episode ``i`` uses seed ``seed + i``).
        seed: First episode seed.
        actor: ``s -> a`` to execute instead of the script (DAgger rounds).
        noise: Std of Gaussian noise added to the executed action (then clipped).

    Returns:
        ``(S, A*, success_rate)``: observations ``(n, obs_dim)``, labels ``(n, act_dim)``, and
        the success rate of the executed behaviour.
    """
    spec = task_spec(task)
    env = make_env(task, seed=seed)
    rng = np.random.default_rng(seed)
    obs_list, act_list, succ = [], [], 0

    def labelled_policy(obs: np.ndarray) -> np.ndarray:
        label = teacher(env, obs)
        act_list.append(label)
        act = label if actor is None else actor(obs)
        if noise > 0:
            act = act + noise * rng.standard_normal(act.shape)
        return np.clip(act, -1.0, 1.0).astype(np.float32)

    try:
        for i in range(episodes):
            episode = run_episode(env, labelled_policy, seed + i,
                                  success_at_any_step=spec.success_at_any_step)
            obs_list.extend(episode.states)  # the observation of every labelled step
            succ += episode.success
    finally:
        env.close()
    return np.asarray(obs_list, np.float32), np.asarray(act_list, np.float32), succ / episodes


def _actor_mean(policy: Any, obs: torch.Tensor) -> torch.Tensor:
    """The mean action ``pi(s)`` of an SB3 ``ActorCriticPolicy`` on normalised ``obs``."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def fit_actor(
    policy: Any,
    obs_norm: np.ndarray,
    actions: np.ndarray,
    epochs: int = 30,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
) -> float:
    """Fit the actor mean of ``policy`` to ``actions`` by MSE (the critic is untouched).

    Args:
        policy: An SB3 ``ActorCriticPolicy``.
        obs_norm: Normalised observations ``(n, obs_dim)``.
        actions: Targets ``(n, act_dim)`` in ``[-1, 1]``.
        epochs: Passes over the data.
        batch_size: Minibatch size.
        lr: Adam learning rate.
        seed: Shuffling seed.

    Returns:
        The final epoch's mean loss.
    """
    params = list(policy.mlp_extractor.policy_net.parameters())
    params += list(policy.action_net.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    x = torch.as_tensor(obs_norm, dtype=torch.float32, device=policy.device)
    y = torch.as_tensor(actions, dtype=torch.float32, device=policy.device)
    gen = torch.Generator().manual_seed(seed)
    loss_fn = nn.MSELoss()
    last = float("nan")
    policy.train()
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=gen)
        total, n = 0.0, 0
        for start in range(0, len(x), batch_size):
            idx = perm[start:start + batch_size]
            loss = loss_fn(_actor_mean(policy, x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            n += len(idx)
        last = total / n
    policy.set_training_mode(False)
    return last


def behaviour_clone(
    model: Any,
    vecnorm: Any,
    task: str,
    *,
    episodes: int = 40,
    rounds: int = 3,
    seed: int = 0,
    noise: float = 0.1,
    epochs: int = 30,
    log_std: float = -2.5,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Warm-start ``model`` (SB3 PPO) and ``vecnorm`` (VecNormalize) by DAgger on the script.

    Args:
        model: The PPO model whose actor is fitted.
        vecnorm: Its VecNormalize; ``obs_rms`` is set to the demo observation statistics.
        task: Task name.
        episodes: Episodes per round.
        rounds: Fits (round 0 = on the noisy script, then DAgger rounds); each fit is
            measured by the next round's rollouts (success of the executed actor).
        seed: Base seed of the demo episodes (round ``r`` uses ``seed + 1000 r + i``).
        noise: Action noise std of round 0 (DART).
        epochs: BC epochs per round.
        log_std: The actor's log standard deviation after the fit.
        log: Optional line logger.

    Returns:
        A summary: samples, per-round success rates of the executed behaviour, final loss.
    """
    teacher = scripted_teacher(task)
    policy = model.policy

    def normalise(obs: np.ndarray) -> np.ndarray:
        return vecnorm.normalize_obs(obs)

    def actor(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(normalise(obs[None]), dtype=torch.float32, device=policy.device)
            return _actor_mean(policy, x)[0].cpu().numpy()

    all_s, all_a, rates, loss = [], [], [], float("nan")
    best: tuple[float, int, Any, Any] | None = None
    for r in range(rounds + 1):
        s, a, rate = collect_labelled(task, teacher, episodes, seed + 1000 * r,
                                      actor=None if r == 0 else actor,
                                      noise=noise if r == 0 else 0.0)
        rates.append(rate)
        if r > 0 and (best is None or rate > best[0]):  # the fit of round r - 1 ran here
            best = (rate, r - 1, copy.deepcopy(policy.state_dict()),
                    (vecnorm.obs_rms.mean.copy(), vecnorm.obs_rms.var.copy()))
        if r == rounds:
            break
        all_s.append(s)
        all_a.append(a)
        obs = np.concatenate(all_s)
        vecnorm.obs_rms.mean = obs.mean(0).astype(np.float64)
        vecnorm.obs_rms.var = obs.var(0).astype(np.float64)
        vecnorm.obs_rms.count = float(len(obs))
        loss = fit_actor(policy, normalise(obs), np.concatenate(all_a), epochs=epochs, seed=seed)
        if log:
            log(f"warm start round {r}: executed success {rate:.2f}, {len(obs)} samples, "
                f"BC loss {loss:.4f}")
    assert best is not None
    policy.load_state_dict(best[2])
    vecnorm.obs_rms.mean, vecnorm.obs_rms.var = best[3]
    if log:
        log(f"warm start: keeping the fit of round {best[1]} (success {best[0]:.2f})")
    frozen = FrozenRunningMeanStd(shape=vecnorm.obs_rms.mean.shape)
    frozen.mean, frozen.var, frozen.count = (vecnorm.obs_rms.mean, vecnorm.obs_rms.var,
                                             vecnorm.obs_rms.count)
    vecnorm.obs_rms = frozen
    with torch.no_grad():
        policy.log_std.fill_(log_std)
    return {"samples": int(sum(len(s) for s in all_s)), "round_success": rates,
            "kept_round": best[1], "kept_success": best[0],
            "bc_loss": loss, "episodes_per_round": episodes, "rounds": rounds,
            "noise": noise, "log_std": log_std}
