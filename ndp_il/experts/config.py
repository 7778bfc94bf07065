"""The options of a PPO expert run, checked (types, ranges, choices) in one dataclass.

Notation: ``s`` observation, ``a`` action; a rollout is ``n_steps`` steps of each of the
``n_envs`` environments. The paper's PPO hyper-parameters themselves are
:data:`ndp_il.experts.ppo.PPO_HYPERPARAMETERS`; ``learning_rate`` and ``target_kl`` override
them (a new run only).
"""

from __future__ import annotations

from dataclasses import dataclass

from ndp_il.core.config import StrictConfig, option
from ndp_il.core.seeding import MAX_SEED

ROLLOUT_STEPS = 2048
"""Environment steps per PPO rollout (all envs together), as the paper's PPO."""


@dataclass(frozen=True)
class PPOConfig(StrictConfig):
    """Options of :func:`ndp_il.experts.training.train_expert`.

    Attributes:
        steps: PPO environment steps in total (after the warm start); a resumed run trains
            the remaining ``steps - num_timesteps``.
        seed: Seeds torch/NumPy, the envs and the warm-start demos.
        n_envs: Parallel environments (``DummyVecEnv``).
        warm_start: ``"scripted"`` (behaviour cloning from the scripted controller first) or
            ``"none"``.
        n_steps: Steps per env per rollout (default ``2048 // n_envs``).
        checkpoint_every: Checkpoint period in environment steps.
        warm_episodes: Scripted/DAgger episodes per warm-start round (default 40 for Jaco, 20
            for Meta-World).
        warm_rounds: Warm-start rounds (see :func:`ndp_il.experts.warm_start.behaviour_clone`).
        warm_noise: Action noise std of the scripted demos of round 0, at most 1 (the
            half-width of the action range ``[-1, 1]``: above it the clipping, not the noise,
            decides what is executed, as for ``ndp-il collect --action-noise``).
        warm_epochs: BC epochs per warm-start round.
        warm_log_std: The actor's ``log_std`` after the warm start.
        critic_warmup: The first PPO steps train the critic only (actor and ``log_std``
            frozen), so that the first actor updates use a value baseline fitted to the
            cloned policy rather than a random one (default: 10 rollouts after a scripted
            warm start, 0 without one); counted in ``steps``.
        learning_rate: Adam step size instead of the paper's 3e-4 (a new run only).
        target_kl: SB3's KL early stop of each update (a new run only); None (the paper's
            PPO) is off.
        select_every: Checkpoint selection: every this many rollouts of actor training (and
            once before it) the deterministic policy is validated and the best one kept in
            ``best/``, which ``load_expert`` then loads (a new run only; 0 = off).
        select_episodes: Validation episodes per selection.
        select_seed: Seed of validation episode 0 (disjoint from ``eval_seed``'s range).
        eval_episodes: Seeded evaluation episodes at the end (0: skip); written to the card.
        eval_seed: Evaluation episode ``i`` uses seed ``eval_seed + i``.
    """

    steps: int = option(1_000_000, low=0)
    seed: int = option(0, low=0, high=MAX_SEED)
    n_envs: int = option(2, low=1, high=64)
    warm_start: str = option("scripted", choices=("scripted", "none"))
    n_steps: int | None = option(None, low=1)
    checkpoint_every: int = option(20 * ROLLOUT_STEPS, low=1)
    warm_episodes: int | None = option(None, low=1)
    warm_rounds: int = option(4, low=1)
    warm_noise: float = option(0.1, low=0.0, high=1.0)
    warm_epochs: int = option(30, low=1)
    warm_log_std: float = option(-2.5, low=-20.0, high=2.0)
    critic_warmup: int | None = option(None, low=0)
    learning_rate: float | None = option(None, low=0.0, low_open=True, high=1.0)
    target_kl: float | None = option(None, low=0.0, low_open=True)
    select_every: int = option(0, low=0)
    select_episodes: int = option(50, low=1)
    select_seed: int = option(50_000, low=0, high=MAX_SEED)
    eval_episodes: int = option(100, low=0)
    eval_seed: int = option(10_000, low=0, high=MAX_SEED)
