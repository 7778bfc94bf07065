"""A PPO expert as a :class:`~ndp_il.envs.runner.PolicySource`: what ``collect`` rolls out.

:class:`NoisySource` executes a source's action plus Gaussian noise (DART, Laskey et al.
2017: ``collect --action-noise S``): ``a_exec = clip(a + S n, -1, 1)``, ``n ~ N(0, I)`` drawn
from a generator seeded by the episode's reset seed alone, so any worker count gives the same
episodes; ``collect`` records the clean ``a`` as the label beside ``a_exec``. The label is
the ``a`` computed for the step (``ActingPolicy.label``), so the expert is asked once per
step, and any source can be perturbed.

The source names the expert (a task's shipped one, or a folder) instead of holding it, so it
pickles small into worker processes (``collect --workers W``) and each process loads the
expert once; a process that already loaded it (the caller) reuses that copy. The expert acts
on ``s`` alone (``camera`` None: it reads no frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ndp_il.envs.runner import ActingPolicy

_LOADED: dict[tuple[str, str | None], Any] = {}  # (task, folder) -> Expert, per process


@dataclass(frozen=True)
class ExpertSource:
    """The expert of ``task``: its shipped one (``folder`` None) or the one in ``folder``.

    Attributes:
        task: The task it acts in.
        folder: An expert folder (None: the task's shipped expert, whatever folders the
            current directory holds).
        camera: Always None (a state policy).
    """

    task: str
    folder: str | None = None
    camera: str | None = None

    def load(self):
        """The :class:`~ndp_il.experts.card.Expert` (loaded once per process).

        Raises:
            NdpError: A missing or corrupt expert, or one of another task.
        """
        key = (self.task, self.folder)
        if key not in _LOADED:
            from ndp_il.experts import load_expert

            _LOADED[key] = load_expert(Path(self.folder) if self.folder else self.task,
                                       task=self.task)
        return _LOADED[key]

    def remember(self, expert) -> None:
        """Use ``expert`` (already loaded, of this source's task and folder) in this process."""
        _LOADED[(self.task, self.folder)] = expert

    def build(self, env) -> ActingPolicy:  # noqa: D102 - the protocol's
        return ActingPolicy(self.load().act)


NOISE_STREAM = 0xDA27
"""Mixed into each episode's noise generator seed (``[NOISE_STREAM, episode seed]``)."""


@dataclass(frozen=True)
class NoisySource:
    """``inner``'s policy with its actions perturbed by Gaussian noise of scale ``scale``.

    Attributes:
        inner: The clean policy (its ``build`` gives the actions labelled).
        scale: Standard deviation per action entry, in the action's units (one value, or one
            per entry).
    """

    inner: Any
    scale: tuple[float, ...]

    @property
    def task(self) -> str:  # noqa: D102 - the protocol's
        return self.inner.task

    @property
    def camera(self) -> str | None:  # noqa: D102 - the protocol's
        return self.inner.camera

    def build(self, env) -> ActingPolicy:  # noqa: D102 - the protocol's
        clean = self.inner.build(env)
        scale = np.asarray(self.scale, dtype=np.float64)
        state = {"rng": np.random.default_rng([NOISE_STREAM, 0])}

        def begin(seed: int) -> None:
            clean.begin(seed)
            state["rng"] = np.random.default_rng([NOISE_STREAM, int(seed)])

        def act(s):
            a = np.asarray(clean.act(s), dtype=np.float32)
            state["label"] = a
            noise = state["rng"].standard_normal(a.shape) * scale
            return np.clip(a + noise, -1.0, 1.0).astype(np.float32)

        return ActingPolicy(act, clean.reset, begin, label=lambda: state["label"])
