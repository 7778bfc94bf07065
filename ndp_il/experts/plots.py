"""The learning curves of an expert's training: ``training.png``.

Notation: ``R`` the undiscounted episode return ``sum_t r_t``, success = the task predicate
``info["is_success"]`` (Jaco: at the last step; Meta-World: at any step).

:func:`plot_training` draws the training and validation success rates and the return from an
expert folder's ``metrics.jsonl`` and ``card.json`` (:mod:`ndp_il.experts.card`); training
redraws ``training.png`` in the folder at the end of every run.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ndp_il.core.atomic import FILE, atomic_output, replace_file
from ndp_il.core.errors import NdpError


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

