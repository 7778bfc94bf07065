"""A PPO expert as a :class:`~ndp_il.envs.runner.PolicySource`: what ``collect`` rolls out.

The source names the expert (a task's shipped one, or a folder) instead of holding it, so it
pickles into spawned worker processes (``collect --workers W --video``) and each process loads
the expert once; a process that already loaded it (the caller, and workers forked from it)
reuses that copy. The expert acts on ``s`` alone (``camera`` None: it reads no frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
