"""What the robot NDP needs: its design choices, one at a time, on validation episodes.

Notation as in :mod:`ndp_il.models.ndp_policy`: the network maps ``s`` to the goal ``g`` and
the weights ``w`` of ``N`` basis functions, the DMP (``alpha_z``, ``m`` Euler steps over the
``k`` control steps of a plan) starts at the robot's ``u0`` with velocity ``du``.

Each variant changes one thing from the NDP the study started from (:data:`STUDY_BASELINE`,
the package's default until the study chose the positions loss and temporal ensembling) and is
trained like Table 1 (:mod:`ndp_il.studies.table1`'s grid: 71 epochs on 100 demonstrations,
the epochs scaled by ``100 / n`` at ``n`` demonstrations so every size takes the same gradient
steps) on each task, at 100 demonstrations and at 10 (the first 10 of the same seeds), and
scored on *validation* episodes (``--episodes`` from seed 500,000, disjoint from the
demonstrations' and from Table 1's evaluation seeds, which never choose anything). The NN
(``mlp``) runs beside them as the reference. The dimensions:

- ``capacity``: NDP with the NN's parameter count (its hidden width reduced to match);
- ``n_basis``: N = 3, 10, 20 (default 5);
- ``alpha_z``: 10, 50 (default 25, ``beta_z = alpha_z / 4``);
- ``m``: integration steps per plan m = k, 3k, 15k (default 7k);
- ``start``: the DMP's start velocity from the demonstrations' labels
  (``--previous-actions labels``), zero, or predicted (default: the executed previous actions);
- ``goal``: absolute instead of relative to ``u0``;
- ``target``: the loss on the DMP's positions instead of on the actions;
- ``ensemble``: ACT's temporal ensembling (replan every step, average the plans covering a
  step with weights ``exp(-0.01 i)``, ACT's coefficient) over plans of ``k = 5`` steps, and
  ``k = 5`` without it where the task's default ``k`` differs (the ensembling's own effect).

After the one-at-a-time grid, :data:`COMBINED_VARIANTS` put its front-runners together, and
``confirm`` trains chosen variants (with the default and the NN beside them) on more training
seeds, so what is adopted rests on more than one seed.

Layout of ``--out``: ``demos<n>/<task>/<variant>-seed<s>{,.eval.json,.log}`` (a Table 1 grid
per size), ``design.md``, ``design.png`` and ``results.json`` (every run, the summary per size,
variant and task, the provenance). A finished run is never redone; a stopped study continues,
also in another session from its committed results file (:func:`restore`).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ndp_il.core.config import MAX_STEPS
from ndp_il.core.errors import NdpError
from ndp_il.core.provenance import provenance
from ndp_il.dmp.rollout import is_euler_stable
from ndp_il.envs.registry import task_spec
from ndp_il.models.ndp_policy import (
    ACT_ENSEMBLE,
    ENSEMBLE_MIN_K,
    NDPPolicyConfig,
    integration_steps,
    plan_length,
)
from ndp_il.studies.study_steps import save_png, write_text
from ndp_il.studies.table1 import (
    TASKS,
    Grid,
    Run,
    StudySettings,
    collect_rows,
    summarise,
)


@dataclass(frozen=True)
class Variant:
    """One design choice: a model and its options on a task (None: the same as the default)."""

    name: str
    dimension: str
    summary: str
    model: str = "ndp"
    config: Callable[[str], dict | None] = field(default=lambda task: {}, compare=False)
    train_args: tuple[str, ...] = ()


def _baseline() -> NDPPolicyConfig:
    return NDPPolicyConfig.from_dict(STUDY_BASELINE)


def _k(task: str) -> int:
    """The study baseline's plan length on ``task`` (the NDP's own rule)."""
    return plan_length(_baseline(), task_spec(task).default_k)


def _m(factor: int) -> Callable[[str], dict | None]:
    def config(task: str) -> dict | None:
        k = _k(task)
        m = min(factor * k, MAX_STEPS)
        return None if m == integration_steps(_baseline(), k) else {"m": m}
    return config


def _other_k(task: str) -> dict | None:
    return None if _k(task) == ENSEMBLE_MIN_K else {"k": ENSEMBLE_MIN_K}


def _ensemble(task: str) -> dict:
    return {"k": max(_k(task), ENSEMBLE_MIN_K), "ensemble": ACT_ENSEMBLE}


def parameter_count(task: str, model: str, config: dict) -> int:
    """Parameters of ``model`` with ``config`` on ``task`` (state inputs)."""
    from ndp_il.models.registry import model_class

    kind = model_class(model, "robot")
    policy = kind(kind.config_class.from_dict(config), task=task)
    return sum(p.numel() for p in policy.parameters())


@functools.cache
def _matched_width(task: str) -> int:
    target = parameter_count(task, "mlp", {})
    return min(range(8, 1025, 4),
               key=lambda h: abs(parameter_count(task, "ndp", {"hidden": h}) - target))


def matched_hidden(task: str) -> dict:
    """NDP's hidden width whose parameter count is nearest the NN's (same depth).

    Searched once per task (about 250 policies are built): :func:`plan` is called by the
    check, the run, the report and the dry run alike.
    """
    return {"hidden": _matched_width(task)}



VARIANTS: tuple[Variant, ...] = (
    Variant("default", "default", "the NDP the study started from (STUDY_BASELINE): N=5, "
            "alpha_z=25, m=7k, executed start, relative goal, action loss, a plan every k steps"),
    Variant("nn", "reference", "the NN (mlp), Table 1's baseline", model="mlp"),
    Variant("capacity", "capacity", "NDP with the NN's parameter count", config=matched_hidden),
    *(Variant(f"n-basis-{n}", "n_basis", f"N = {n} basis functions",
              config=lambda task, n=n: {"n_basis": n}) for n in (3, 10, 20)),
    *(Variant(f"alpha-z-{a}", "alpha_z", f"alpha_z = {a}",
              config=lambda task, a=a: {"alpha_z": float(a)}) for a in (10, 50)),
    *(Variant(f"m-{f}k", "m", f"m = {f}k integration steps", config=_m(f)) for f in (1, 3, 15)),
    Variant("start-labels", "start", "the DMP starts with the labels' velocity",
            train_args=("--previous-actions", "labels")),
    Variant("start-zero", "start", "the DMP starts at rest", config=lambda task: {"start": "zero"}),
    Variant("start-predicted", "start", "the network predicts the start velocity",
            config=lambda task: {"start": "predicted"}),
    Variant("goal-absolute", "goal", "g = k * head_g, not u0 + k * head_g",
            config=lambda task: {"goal": "absolute"}),
    Variant("loss-positions", "target", "the loss on the DMP's positions",
            config=lambda task: {"target": "positions"}),
    Variant("k-5", "ensemble", "k = 5 without ensembling (where the default k differs)",
            config=_other_k),
    Variant("ensemble", "ensemble", f"temporal ensembling of k = {ENSEMBLE_MIN_K} plans "
            f"(exp(-{ACT_ENSEMBLE} i))", config=_ensemble),
)
STUDY_BASELINE: dict[str, Any] = {"n_basis": 5, "alpha_z": 25.0, "start": "observed",
                                  "goal": "relative", "target": "actions", "ensemble": None}
"""The NDP every variant changes one thing from, spelled out: the study's ``default`` keeps
meaning the NDP it started from when the package's defaults change (what it adopts)."""

SINGLE_VARIANTS = {v.name: v for v in VARIANTS}


def combined(*names: str) -> Variant:
    """The changes of several single variants at once (their options merged, left to right).

    Equal to the default on a task (None) only where every part is.
    """
    parts = [SINGLE_VARIANTS[name] for name in names]

    def config(task: str) -> dict | None:
        configs = [part.config(task) for part in parts]
        if all(c is None for c in configs) and not any(p.train_args for p in parts):
            return None
        merged: dict = {}
        for c in configs:
            merged.update(c or {})
        return merged

    return Variant("+".join(names), "combined", " and ".join(p.summary for p in parts),
                   config=config,
                   train_args=tuple(a for p in parts for a in p.train_args))


COMBINED_VARIANTS: tuple[Variant, ...] = (
    combined("loss-positions", "start-predicted"),
    combined("loss-positions", "ensemble"),
    combined("loss-positions", "start-predicted", "ensemble"),
    combined("loss-positions", "n-basis-10"),
)
"""The front-runners of the one-at-a-time grid together (run after it: ``--variants``)."""
VARIANTS = VARIANTS + COMBINED_VARIANTS
VARIANT_NAMES = tuple(v.name for v in VARIANTS)
ONE_AT_A_TIME = tuple(SINGLE_VARIANTS)
"""The study's default grid: every single change (the combinations are asked for by name)."""


@dataclass
class DesignSettings:
    """The study's options (``tools/run_ndp_design.py``)."""

    out: Path = Path("runs/ndp_design")
    demos: Path = Path("datasets/demos_design")
    tasks: tuple[str, ...] = TASKS
    variants: tuple[str, ...] = ONE_AT_A_TIME
    demo_counts: tuple[int, ...] = (100, 10)
    seeds: tuple[int, ...] = (0,)
    confirm: tuple[str, ...] = ()
    """Variants also trained with ``confirm_seeds`` (with the default and the NN beside them)."""
    confirm_seeds: tuple[int, ...] = (1, 2)
    episodes: int = 50
    eval_seed: int = 500_000
    epochs: int = 71
    jobs: int = 2
    demo_seed: int = 0

    def grid(self, demos: int) -> StudySettings:
        """The Table 1 grid of one demonstration count."""
        return StudySettings(out=self.out / f"demos{demos}", demos=self.demos / f"n{demos}",
                             demo_episodes=demos, demo_seed=self.demo_seed,
                             episodes=self.episodes,
                             eval_seed=self.eval_seed,
                             epochs=max(1, math.ceil(self.epochs * 100 / demos)),
                             jobs=self.jobs, videos=0, stop_at_success=True)


def check_settings(s: DesignSettings) -> None:
    """Refuse unknown names and validation seeds that meet the demonstrations' (one line)."""
    unknown = sorted((set(s.variants) | set(s.confirm)) - set(VARIANT_NAMES))
    if unknown:
        raise NdpError(f"unknown variant {unknown[0]!r}; choose from {', '.join(VARIANT_NAMES)}")
    for task in s.tasks:
        task_spec(task)
    if not s.seeds or not s.demo_counts or s.episodes < 1:
        raise NdpError("give at least one seed, one demonstration count and one episode")
    # only-success collection may use up to 20 seeds per demonstration kept
    if s.eval_seed < 20 * max(s.demo_counts) or s.eval_seed + s.episodes > 1_000_000:
        raise NdpError(f"validation seeds {s.eval_seed}..{s.eval_seed + s.episodes - 1} must lie "
                       f"between the demonstrations' and Table 1's evaluation seeds (1000000)")


def diverges(variant: Variant, task: str) -> bool:
    """True where the variant's DMP integration diverges on ``task``, so the NDP refuses it.

    ``m`` Euler steps with stiffness ``alpha_z`` converge only for ``m > alpha_z / 4``
    (:func:`ndp_il.dmp.rollout.euler_factor`); the study's first runs of such variants scored
    0.00 on every task they met, which is what made the NDP check it.
    """
    config = variant.config(task)
    if variant.model != "ndp" or config is None:
        return False
    ndp = NDPPolicyConfig.from_dict({**STUDY_BASELINE, **config})
    k = plan_length(ndp, task_spec(task).default_k)
    return not is_euler_stable(ndp.alpha_z, integration_steps(ndp, k))


def plan(s: DesignSettings) -> list[Run]:
    """The runs of one demonstration count: each variant that differs on each task.

    A variant equal to the default on a task, or one whose integration diverges there
    (:func:`diverges`), is not run.
    """
    confirmed = set(s.confirm) | ({"default", "nn"} if s.confirm else set())
    chosen = [v for v in VARIANTS if v.name in set(s.variants) | confirmed]
    runs = []
    for task in s.tasks:
        for seed in dict.fromkeys((*s.seeds, *s.confirm_seeds)):
            for variant in chosen:
                if seed not in s.seeds and variant.name not in confirmed:
                    continue
                config = variant.config(task)
                if config is None or diverges(variant, task):
                    continue
                if variant.model == "ndp":
                    config = {**STUDY_BASELINE, **config}
                runs.append(Run(task, variant.model, seed, f"{variant.name}-seed{seed}",
                                config, variant.train_args))
    return runs


def restore(s: DesignSettings, results_file: Path) -> int:
    """Put the finished runs of a committed ``results.json`` back as evaluation reports.

    A study longer than a session goes on in the next one from its committed results file:
    each run it lists (same settings; refused otherwise) gets its report back in ``--out``,
    with the figures and the commit it was measured at, so the grid skips it. Returns the
    number of reports written (existing ones are kept).
    """
    try:
        record = json.loads(Path(results_file).read_text())
        settings = record["settings"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
        raise NdpError(f"--resume-from {results_file}: not a design results file ({err})") \
            from None
    for key, ours in (("episodes", s.episodes), ("eval_seed", s.eval_seed),
                      ("epochs", s.epochs)):
        if settings.get(key) != ours:
            raise NdpError(f"--resume-from {results_file} was measured with {key} "
                           f"{settings.get(key)}, not {ours}")
    written = 0
    for row in record.get("runs", []):
        report = s.grid(int(row["demos"])).out / row["task"] / f"{row['name']}.eval.json"
        if report.is_file():
            continue
        report.parent.mkdir(parents=True, exist_ok=True)
        write_text(report, json.dumps({
            "success_rate": row["success_rate"], "success_ci95": row["success_ci95"],
            "mean_return": row["mean_return"], "episodes": row["episodes"],
            "seed": row["eval_seed"], "noise_scale": row.get("noise_scale", 1.0),
            "provenance": {"commit": row.get("commit")},
            "restored_from": str(results_file)}, indent=2))
        written += 1
    return written


def run_study(s: DesignSettings, progress: bool = True) -> dict:
    """Collect, train and score every run not finished yet; then write the report."""
    check_settings(s)
    runs = plan(s)
    for demos in s.demo_counts:
        Grid(s.grid(demos)).run(runs, experts=False, videos=False, progress=progress)
    return write_report(s)


def _variant_of(row: dict) -> str:
    return row["name"].rsplit("-seed", 1)[0]


def write_report(s: DesignSettings, argv: list[str] | None = None) -> dict:
    """``design.md``, ``design.png`` and ``results.json`` from the runs on disk."""
    runs, sizes, missing = plan(s), {}, []
    for demos in s.demo_counts:
        rows, left = collect_rows(s.grid(demos), runs)
        for row in rows:
            row.update(variant=_variant_of(row), demos=demos)
        sizes[demos] = rows
        missing += [f"demos{demos}/{r.task}/{r.name}" for r in left]
    if not any(sizes.values()):
        raise NdpError(f"no finished runs in {s.out}: run the study first")
    summary = {str(n): summarise(rows, key="variant") for n, rows in sizes.items()}
    results = {"settings": {"tasks": list(s.tasks), "variants": list(s.variants),
                            "demo_counts": list(s.demo_counts), "seeds": list(s.seeds),
                            "confirm": list(s.confirm), "confirm_seeds": list(s.confirm_seeds),
                            "episodes": s.episodes, "eval_seed": s.eval_seed,
                            "epochs": s.epochs, "baseline": STUDY_BASELINE},
               "variants": {v.name: {"dimension": v.dimension, "summary": v.summary,
                                     "model": v.model, "train_args": list(v.train_args),
                                     "config": {t: v.config(t) for t in s.tasks},
                                     "diverges": [t for t in s.tasks if diverges(v, t)]}
                            for v in VARIANTS if v.name in set(s.variants) | set(s.confirm)},
               "runs": [r for rows in sizes.values() for r in rows],
               "summary": summary, "missing": missing, "provenance": provenance(argv),
               "commits": sorted({r["commit"] for rows in sizes.values() for r in rows
                                  if r.get("commit")})}
    s.out.mkdir(parents=True, exist_ok=True)
    write_text(s.out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text(s.out / "design.md", design_markdown(results))
    plot_design(results, s.out / "design.png")
    return results


DIVERGES = "div."
"""A cell whose DMP integration diverges: the NDP refuses the variant there (no run)."""


def design_cell(results: dict, summary: dict, name: str, task: str) -> dict | str | None:
    """The variant's figures on ``task`` (the default's where it is the same), or DIVERGES."""
    if task in results["variants"][name].get("diverges", []):
        return DIVERGES
    if results["variants"][name]["config"].get(task, {}) is None:
        return summary.get(task, {}).get("default")
    return summary.get(task, {}).get(name)


def _mean(cell: dict | str | None) -> str:
    if cell is None or isinstance(cell, str):
        return cell or "-"
    if cell["n"] == 1:
        return f"{cell['mean']:.2f}"
    return f"{cell['mean']:.2f} +- {cell['std']:.2f} ({cell['n']})"


def design_markdown(results: dict) -> str:
    """One table per demonstration count: variant x task validation success, its mean."""
    tasks, lines = results["settings"]["tasks"], []
    for demos, summary in results["summary"].items():
        lines += [f"## {demos} demonstrations (validation success, mean over training seeds)",
                  "", "| variant | " + " | ".join(tasks) + " | mean | >= NN |",
                  "|---|" + "---:|" * (len(tasks) + 2)]
        for name in results["variants"]:
            cells = [design_cell(results, summary, name, t) for t in tasks]
            known = [0.0 if c == DIVERGES else c["mean"] for c in cells if c is not None]
            nn = [summary.get(t, {}).get("nn") for t in tasks]
            wins = sum(1 for c, r in zip(cells, nn, strict=True)
                       if isinstance(c, dict) and r is not None and c["mean"] >= r["mean"])
            mean = f"{sum(known) / len(known):.2f}" if len(known) == len(tasks) else "-"
            lines.append(f"| {name} | " + " | ".join(_mean(c) for c in cells) +
                         f" | {mean} | {wins if name != 'nn' else '-'} |")
        lines.append("")
    lines.append("A variant equal to the default on a task (m = 7k, k = 5 where it is the "
                 "default) shows the default's figure there. A cell over several training "
                 "seeds reads mean +- std (seeds); the rest are one seed. "
                 f"{DIVERGES}: m Euler steps with this alpha_z diverge (m <= alpha_z / 4), "
                 "so the NDP refuses the variant there; it counts 0 in the mean.")
    if results["missing"]:
        lines.append(f"{len(results['missing'])} runs not finished.")
    return "\n".join(lines) + "\n"


def plot_design(results: dict, path: Path) -> None:
    """A heat map per demonstration count: variants x tasks, annotated with the success."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks, names = results["settings"]["tasks"], list(results["variants"])
    sizes = list(results["summary"])
    fig, axes = plt.subplots(1, len(sizes), figsize=(2.2 + 1.1 * len(tasks) * len(sizes),
                                                     0.9 + 0.32 * len(names)), squeeze=False)
    for ax, demos in zip(axes[0], sizes, strict=True):
        summary = results["summary"][demos]
        grid = np.full((len(names), len(tasks)), np.nan)
        for i, name in enumerate(names):
            for j, task in enumerate(tasks):
                cell = design_cell(results, summary, name, task)
                if isinstance(cell, dict):
                    grid[i, j] = cell["mean"]
                elif cell == DIVERGES:
                    ax.text(j, i, DIVERGES, ha="center", va="center", fontsize=7)
        ax.imshow(grid, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        for (i, j), value in np.ndenumerate(grid):
            if not np.isnan(value):
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if value < 0.6 else "black")
        ax.set_xticks(range(len(tasks)), tasks)
        ax.set_yticks(range(len(names)), names if ax is axes[0][0] else [""] * len(names))
        ax.set_title(f"{demos} demonstrations", fontsize=9)
    fig.suptitle("NDP design choices: validation success (one change at a time)", fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def describe(s: DesignSettings) -> list[dict[str, Any]]:
    """The planned runs as rows (``--dry-run``): size, task, variant, its train command."""
    from ndp_il.studies.table1 import train_command

    rows = []
    for demos in s.demo_counts:
        grid = s.grid(demos)
        rows += [{"demos": demos, "task": r.task, "name": r.name,
                  "command": train_command(grid, r)} for r in plan(s)]
    return rows
