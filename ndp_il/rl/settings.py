"""The settings of an RL run: the paper's appendix, the per-task DMP constants, the algorithm.

Notation as in :mod:`ndp_il.rl`: ``k`` control steps per chunk, ``m`` Euler steps of the DMP
per chunk, ``N`` basis functions, ``alpha_z`` the stiffness (``beta_z = alpha_z / 4``),
``alpha_x`` the phase decay, ``tau`` the chunk's temporal scale, ``y0`` / ``g`` / ``w`` the
DMP's start, goal and weights.

The algorithms (:data:`ALGOS`):

- ``ndp``: the network maps the chunk-start ``s`` to ``(g, w)``; the DMP started at the
  robot's own ``y0`` and velocity gives the ``k`` sub-step actions (the Gaussian's means).
- ``ppo-multi``: the network outputs ``k`` actions at once; sub-step ``j``'s mean is the
  ``j``-th.
- ``ppo``: plain PPO, ``k = 1``: the policy sees every step.

PPO's settings are the paper's appendix (:data:`ndp_il.experts.ppo.PPO_HYPERPARAMETERS`:
lr 3e-4, gamma 0.99, GAE 0.95, clip 0.1, 10 epochs, 32 minibatches of a 2048-step batch,
entropy 0, observation and return normalisation, [100, 100] tanh networks). ``N`` and
``alpha_z`` per task (:data:`TASK_DMP`) are the authors' code's (Throw 5 / 5, Push 6 / 10,
Soccer 6 / 15, Faucet 6 / 5); the paper gives no Pick value and its authors ran no Pick, so
Pick takes behaviour cloning's defaults (5 / 25); a task plugin too. ``k = 5`` and
``m = 35`` as the paper; ``dmp_mode`` (``full``; ``only_g``: ``w = 0``, only ``g``
learned; ``learned_alpha``: ``alpha_z`` learned) for the ablations; ``alpha_x = 1``,
``tau = 1`` and ``w_scale = 50`` as behaviour cloning's NDP
(:class:`ndp_il.models.ndp_policy.NDPPolicyConfig`; ``w = w_scale k head_w`` and
``g = y0 + k head_g``, in action units).
"""

from __future__ import annotations

from dataclasses import dataclass

from ndp_il.core.config import MAX_BASIS, MAX_STEPS, StrictConfig, option
from ndp_il.core.errors import OptionError, param
from ndp_il.core.seeding import MAX_SEED
from ndp_il.dmp.basis import KERNELS
from ndp_il.experts.ppo import PPO_HYPERPARAMETERS

ALGOS: tuple[str, ...] = ("ndp", "ppo-multi", "ppo")
"""The ``--algo`` choices."""
DMP_MODES: tuple[str, ...] = ("full", "only_g", "learned_alpha")
"""The ``--dmp-mode`` choices (:data:`ndp_il.dmp.layer.MODES`)."""
DEVICES: tuple[str, ...] = ("cpu", "cuda", "auto")
"""The ``--device`` choices (``auto``: cuda when available)."""
TASK_DMP: dict[str, tuple[int, float]] = {
    "throw": (5, 5.0),
    "pick": (5, 25.0),
    "push": (6, 10.0),
    "soccer": (6, 15.0),
    "faucet": (6, 5.0),
}
"""``(N, alpha_z)`` of the NDP per task (see the module docstring for where they come from)."""
DEFAULT_DMP: tuple[int, float] = (5, 25.0)
"""``(N, alpha_z)`` of a task :data:`TASK_DMP` does not name: behaviour cloning's defaults."""


@dataclass(frozen=True)
class RLSettings(StrictConfig):
    """Every option of an RL run, recorded in its folder (``settings.json``).

    ``eval_every`` control steps (0: never) the deterministic policy is validated on
    ``eval_episodes`` episodes (:func:`ndp_il.rl.acting.validate`).

    ``k``, ``n_basis`` and ``alpha_z`` of None take the algorithm's and task's defaults
    (:meth:`resolved`); a run's file records the resolved values.
    """

    task: str = "throw"
    algo: str = option("ndp", choices=ALGOS)
    steps: int = option(1_000_000, low=1)
    seed: int = option(0, low=0, high=MAX_SEED)
    k: int | None = option(None, low=1, high=MAX_STEPS)
    m: int = option(35, low=1, high=MAX_STEPS)
    n_basis: int | None = option(None, low=1, high=MAX_BASIS)
    alpha_z: float | None = option(None, low=0.0, low_open=True)
    alpha_x: float = option(1.0, low=0.0, low_open=True)
    tau: float = option(1.0, low=0.0, low_open=True)
    w_scale: float = option(50.0, low=0.0, low_open=True)
    kernel: str = option("gaussian", choices=KERNELS)
    dmp_mode: str = option("full", choices=DMP_MODES)
    critic_heads: int | None = option(None, low=1, high=MAX_STEPS)
    fresh_reward: bool = False
    learning_rate: float = option(PPO_HYPERPARAMETERS["learning_rate"], low=0.0, low_open=True)
    gamma: float = option(PPO_HYPERPARAMETERS["gamma"], low=0.0, high=1.0)
    gae_lambda: float = option(PPO_HYPERPARAMETERS["gae_lambda"], low=0.0, high=1.0)
    clip_range: float = option(PPO_HYPERPARAMETERS["clip_range"], low=0.0, low_open=True)
    n_epochs: int = option(PPO_HYPERPARAMETERS["n_epochs"], low=1)
    n_steps: int = option(PPO_HYPERPARAMETERS["batch"], low=2)
    batch_size: int = option(PPO_HYPERPARAMETERS["batch"] // PPO_HYPERPARAMETERS["n_minibatches"],
                             low=2)
    ent_coef: float = option(PPO_HYPERPARAMETERS["ent_coef"], low=0.0)
    vf_coef: float = option(PPO_HYPERPARAMETERS["vf_coef"], low=0.0)
    max_grad_norm: float = option(PPO_HYPERPARAMETERS["max_grad_norm"], low=0.0, low_open=True)
    adam_eps: float = option(PPO_HYPERPARAMETERS["adam_eps"], low=0.0, low_open=True)
    hidden: int = option(PPO_HYPERPARAMETERS["hidden"][0], low=1, high=4096)
    log_std_init: float = option(0.0, low=-20.0, high=2.0)
    checkpoint_every: int = option(5, low=1)
    eval_every: int = option(20_000, low=0)
    eval_episodes: int = option(20, low=1, high=100_000)
    device: str = option("cpu", choices=DEVICES)

    def resolved(self) -> RLSettings:
        """The settings with every default filled in for the task and algorithm.

        Raises:
            OptionError: ``k`` other than 1 for ``ppo``, ``critic_heads`` other than 1 or
                ``k``, ``m < k``, or a batch smaller than a minibatch.
        """
        import dataclasses

        from ndp_il.envs.registry import task_spec

        task_spec(self.task)  # an unknown task: one line listing the choices
        if self.algo == "ppo" and self.k not in (None, 1):
            raise OptionError(f"{param('algo', 'ppo')} acts every step ({param('k')} 1); "
                              f"got {param('k')} {self.k} (use ppo-multi or ndp)")
        k = 1 if self.algo == "ppo" else (self.k or 5)
        heads = k if self.critic_heads is None else self.critic_heads
        if heads not in (1, k):
            raise OptionError(f"{param('critic_heads')} must be 1 (one shared value) or k = {k} "
                              f"(one head per sub-step), got {heads}")
        if self.algo == "ndp" and self.m < k:
            raise OptionError(f"{param('m')} must be >= {param('k')} (one DMP state per "
                              f"sub-step at most), got m={self.m}, k={k}")
        if self.dmp_mode != "full" and self.algo != "ndp":
            raise OptionError(f"{param('dmp_mode')} {self.dmp_mode} is an NDP option; "
                              f"{param('algo')} {self.algo} has no DMP")
        if self.batch_size > self.n_steps:
            raise OptionError(f"{param('batch_size')} {self.batch_size} is larger than the "
                              f"rollout ({param('n_steps')} {self.n_steps})")
        n_basis, alpha_z = TASK_DMP.get(self.task, DEFAULT_DMP)
        return dataclasses.replace(
            self, k=k, critic_heads=heads,
            n_basis=self.n_basis if self.n_basis is not None else n_basis,
            alpha_z=self.alpha_z if self.alpha_z is not None else alpha_z)

    @property
    def stale_reward(self) -> bool:
        """Whether the sub-step reward reads the chunk-start world (NDP, PPO-multi by default).

        PPO sees every step, so its reward is the task's own (fresh) one.
        """
        return self.algo != "ppo" and not self.fresh_reward
