"""The SB3 policies of ``ndp-il rl``: NDP, PPO-multi and PPO, with the multi-action critic.

Notation as in :mod:`ndp_il.rl`: ``s_c`` the chunk-start observation (normalised), ``j``
the sub-step index of a sample, ``k`` sub-steps per chunk, ``y0`` / ``du`` the DMP's start
and velocity in action units, ``g`` the goal, ``w (D, N)`` the weights, ``m`` Euler steps,
``tau``, ``alpha_z``, ``alpha_x``.

:class:`ChunkPolicy` is a Stable-Baselines3 ``MultiInputActorCriticPolicy`` (not a fork of
PPO) over :class:`ndp_il.rl.chunk_env.ChunkEnv`'s observation. Two ``[100, 100]`` tanh MLPs
read ``s_c`` only (:class:`ChunkStartFeatures`): the actor's and the critic's. Per sample:

- **actor**: the head gives the ``k`` sub-step means ``mu_0 .. mu_{k-1}`` of the chunk
  (:meth:`ChunkPolicy.sub_step_means`) and sub-step ``j``'s action is drawn from
  ``N(mu_j, diag(exp(log_std))^2)``, ``log_std`` state-independent and learned (SB3's
  ``DiagGaussianDistribution``). NDP: the head is ``(head_g, head_w)``, ``g = y0 + k
  head_g``, ``w = w_scale k head_w``, the DMP started at the robot's own ``(y0, du)`` (the
  raw ``start_state`` and previous actions through the task's
  :meth:`~ndp_il.envs.registry.DMPState.start`) is integrated for ``m`` steps by
  :func:`ndp_il.dmp.step_rollout` (behaviour cloning's NDP's call and constants), and
  :meth:`~ndp_il.envs.registry.DMPState.actions` turns its ``k`` states into the means.
  PPO-multi: the head is the ``k`` means themselves. PPO: ``k = 1``. The DMP's ``mode``
  (:data:`ndp_il.dmp.layer.MODES`, the ablations): ``full``; ``only_g`` (the head is
  ``head_g`` alone, ``w = 0``: only the goal is learned); ``learned_alpha`` (``alpha_z`` a
  learned parameter of the policy, starting at the task's value, clamped to
  :data:`ALPHA_BOUNDS` as behaviour cloning's :class:`~ndp_il.dmp.layer.DMPLayer`).
- **critic**: ``critic_heads`` linear value heads; with ``k`` heads sample ``j`` reads head
  ``j`` (the multi-action critic), with 1 every sample reads the one.

Every sample's log-probability and value are computed from its own ``s_c`` and ``j``, at
collection and at every PPO epoch alike, so SB3's ratio of sub-step ``j`` is
``pi_new(a_j | s_c, j) / pi_old(a_j | s_c, j)`` with sub-step ``j``'s own stored
log-probability.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from ndp_il.dmp import step_rollout
from ndp_il.envs.registry import task_spec

ALPHA_BOUNDS: tuple[float, float] = (0.5, 30.0)
"""The clamp range of a learned ``alpha_z`` (:class:`ndp_il.dmp.layer.DMPLayer`'s)."""


class ChunkStartFeatures(BaseFeaturesExtractor):
    """The networks' input: the normalised chunk-start observation ``s_c`` (key ``s``)."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        super().__init__(observation_space, features_dim=int(observation_space["s"].shape[0]))

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:  # noqa: D102
        return observations["s"]


class ChunkPolicy(MultiInputActorCriticPolicy):
    """NDP / PPO-multi / PPO actor with a ``critic_heads``-head critic (module docstring).

    Args:
        observation_space: :class:`~ndp_il.rl.chunk_env.ChunkEnv`'s dict space.
        action_space: The task's action box.
        lr_schedule: SB3's learning-rate schedule.
        algo: ``ndp``, ``ppo-multi`` or ``ppo``.
        task: The task (its :class:`~ndp_il.envs.registry.DMPState`).
        k: Sub-steps per chunk.
        critic_heads: 1 or ``k``.
        dmp: NDP's constants: ``m``, ``n_basis``, ``alpha_z``, ``alpha_x``, ``tau``,
            ``w_scale``, ``kernel`` (unused by PPO and PPO-multi).
        **kwargs: SB3's (``net_arch``, ``activation_fn``, ``log_std_init``, ...).
    """

    def __init__(self, observation_space: spaces.Dict, action_space: spaces.Box,
                 lr_schedule: Any, *, algo: str, task: str, k: int, critic_heads: int,
                 dmp: dict[str, Any], **kwargs: Any) -> None:
        # read by _build, which SB3's constructor calls
        self.algo, self.task, self.k, self.critic_heads = algo, task, int(k), int(critic_heads)
        self.dmp = dict(dmp)
        self.dmp_state = task_spec(task).y
        kwargs.setdefault("features_extractor_class", ChunkStartFeatures)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(algo=self.algo, task=self.task, k=self.k, critic_heads=self.critic_heads,
                    dmp=self.dmp)
        return data

    def _build(self, lr_schedule: Any) -> None:
        """SB3's networks, then the sub-step action head and the multi-head critic."""
        super()._build(lr_schedule)
        if not isinstance(self.action_dist, DiagGaussianDistribution):
            raise ValueError("ChunkPolicy needs a continuous (Box) action space")
        act = int(np.prod(self.action_space.shape))
        mode = self.dmp.get("mode", "full")
        if self.algo == "ndp":
            outputs = self.dmp_state.dim * (1 + (0 if mode == "only_g"
                                                 else int(self.dmp["n_basis"])))
        else:
            outputs = self.k * act
        self.action_net = nn.Linear(self.mlp_extractor.latent_dim_pi, outputs)
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, self.critic_heads)
        if self.ortho_init:  # SB3's gains for its own heads
            self.action_net.apply(partial(self.init_weights, gain=0.01))
            self.value_net.apply(partial(self.init_weights, gain=1.0))
        if self.algo == "ndp" and mode == "learned_alpha":
            self.alpha_z = nn.Parameter(torch.tensor(float(self.dmp["alpha_z"])))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    # ---------------------------------------------------------------- the sub-step maths
    def _latents(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.extract_features(obs)
        return self.mlp_extractor(features)

    def sub_step_means(self, obs: dict[str, torch.Tensor],
                       latent_pi: torch.Tensor | None = None) -> torch.Tensor:
        """The chunk's ``k`` Gaussian means ``(B, k, act)`` for the chunk-start ``obs``."""
        if latent_pi is None:
            latent_pi = self._latents(obs)[0]
        head = self.action_net(latent_pi)
        batch = head.shape[0]
        if self.algo != "ndp":
            return head.view(batch, self.k, -1)
        d, state = self.dmp, self.dmp_state
        y0, du = state.start(obs["start_state"], obs["previous_action"], obs["action_before"])
        dim, n_basis = state.dim, int(d["n_basis"])
        g = y0 + self.k * head[:, :dim]
        mode = d.get("mode", "full")
        if mode == "only_g":
            w = head.new_zeros((batch, dim, n_basis))
        else:
            w = (d["w_scale"] * self.k) * head[:, dim:].reshape(batch, dim, n_basis)
        learned = mode == "learned_alpha"
        alpha_z = self.alpha_z.clamp(*ALPHA_BOUNDS) if learned else d["alpha_z"]
        traj = step_rollout(w, g, y0, du * (self.k / d["tau"]), m=int(d["m"]), k=self.k,
                            alpha_z=alpha_z, alpha_x=d["alpha_x"], tau=d["tau"],
                            kernel=d["kernel"], scale_forcing=False,
                            method="reference" if learned else "auto")
        return state.actions(y0, traj.y)

    @staticmethod
    def sub_step_index(obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``j (B,)`` of each sample, from its one-hot ``substep``."""
        return obs["substep"].argmax(dim=1)

    def _mean(self, obs: dict[str, torch.Tensor], latent_pi: torch.Tensor) -> torch.Tensor:
        means = self.sub_step_means(obs, latent_pi)
        j = self.sub_step_index(obs)
        return means[torch.arange(len(j), device=means.device), j]

    def _value(self, obs: dict[str, torch.Tensor], latent_vf: torch.Tensor) -> torch.Tensor:
        heads = self.value_net(latent_vf)
        if self.critic_heads == 1:
            return heads
        return heads.gather(1, self.sub_step_index(obs)[:, None])

    def _distribution(self, obs: dict[str, torch.Tensor], latent_pi: torch.Tensor):
        return self.action_dist.proba_distribution(self._mean(obs, latent_pi), self.log_std)

    # ---------------------------------------------------------------- SB3's interface
    def forward(self, obs: dict[str, torch.Tensor], deterministic: bool = False):
        """``(actions, values, log_prob)`` of a batch of samples (each its own ``j``)."""
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._distribution(obs, latent_pi)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        return (actions.reshape((-1, *self.action_space.shape)), self._value(obs, latent_vf),
                log_prob)

    def evaluate_actions(self, obs: dict[str, torch.Tensor], actions: torch.Tensor):
        """``(values, log_prob, entropy)`` of stored samples, each from its ``s_c`` and ``j``."""
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._distribution(obs, latent_pi)
        return (self._value(obs, latent_vf), distribution.log_prob(actions),
                distribution.entropy())

    def get_distribution(self, obs: dict[str, torch.Tensor]):
        """The Gaussian of each sample's action."""
        return self._distribution(obs, self._latents(obs)[0])

    def predict_values(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """Each sample's value: head ``j`` (or the one head)."""
        return self._value(obs, self._latents(obs)[1])
