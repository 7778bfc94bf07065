"""The RL studies: NDP vs PPO-multi vs PPO (the paper's Figure 4) and the NDP ablations.

Notation as in :mod:`ndp_il.rl`: a *run* is one ``ndp-il rl train`` of one algorithm (or one
ablation variant) with one training seed on one task, for ``steps`` environment (control)
steps, every sub-step one step. Its *validation curve* is ``eval.csv`` (success rate ``v(t)``
of the deterministic policy on ``eval_episodes`` validation episodes, seeds
:data:`~ndp_il.rl.acting.VALIDATION_SEED` ``+ i``, at ``t = 0``, about every ``eval_every``
steps and at the end); its *final success* is ``ndp-il eval`` on ``episodes`` evaluation
episodes (seeds ``eval_seed + i``, 1,000,000 by default: Table 1's). The *area under the
curve* is the mean validation success over training, ``AUC = 1/T int_0^T v(t) dt`` by the
trapezoid rule over the rows (in [0, 1]). Mean +- std are over training seeds (population
std).

Steps, each skipped when its output exists, so a grid that stops anywhere continues where it
stopped and a finished run is never redone:

1. per run ``ndp-il rl train`` (``--resume`` when the run folder has a checkpoint, so a killed
   run continues exactly; ``--overwrite`` of a folder that has none);
2. then ``ndp-il eval`` of the run folder into ``<run>.eval.json``.

Every step is a ``python -m ndp_il.cli`` subprocess with one torch thread
(:func:`ndp_il.studies.study_steps.run_cli`), ``jobs`` at a time. The settings the results depend on
(:data:`RESULT_SETTINGS`) are recorded in ``grid.json`` by the first run and a later one with
other values is refused in one line. ``--plan DIR`` writes the same steps as independent shell
lines (``stage1.txt``: one line per run; ``stage2.txt``: the report) with Table 1's line
runner and a SLURM submitter.

Folder layout of ``out``::

    <task>/<name>/             the rl train run (settings.json, metrics.csv, eval.csv, checkpoint/)
    <task>/<name>.eval.json    its final evaluation
    <task>/<name>.log          the subprocesses' output
    grid.json                  the recorded settings
    compare: rl_curves.png  rl_table.md  results.json
    ablate:  rl_ablate_<dimension>.png  rl_ablation.md  results.json

Run names: ``<algo>-seed<s>`` (compare, and the ablations' default NDP, shared by every
dimension), ``ndp-<dimension><value>-seed<s>`` (an ablation variant; ``ndp-learned_alpha-`` and
``ndp-goal_only-seed<s>`` for the two of one value).
"""

from __future__ import annotations

import json
import shlex
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ndp_il.core.errors import NdpError
from ndp_il.core.provenance import provenance
from ndp_il.dmp.basis import KERNELS
from ndp_il.envs.registry import task_names
from ndp_il.studies.study_steps import (
    RUN_LINE_SCRIPT,
    run_cli,
    save_png,
    shell_line,
    write_text,
)
from ndp_il.studies.table1 import COST_ORDER

ALGO_LABELS = {"ppo": "PPO", "ppo-multi": "PPO-multi", "ndp": "NDP"}
SETTINGS_FILE = "grid.json"
HIDDEN_OPTIONS = {"n_steps": "--n-steps", "batch_size": "--batch-size",
                  "n_epochs": "--n-epochs", "max_steps": "--max-steps"}
"""Test-size ``rl train`` options a grid may pass on (not shown in --help)."""
RESULT_SETTINGS = {"study": "rl compare/ablate", "steps": "--steps",
                   "eval_every": "--eval-every", "eval_episodes": "--eval-episodes",
                   "episodes": "--episodes", "eval_seed": "--seed",
                   **HIDDEN_OPTIONS}
"""The settings a grid's results depend on, with their options: recorded in ``grid.json``."""
DEFAULT_GROUP = "default"
"""The ablations' group of the default NDP (every dimension's reference)."""


DIMENSIONS: dict[str, tuple[str, tuple[Any, ...]]] = {
    "n_basis": ("--n-basis", (2, 6, 10, 15, 20)),
    "k": ("--k", (3, 5, 7, 10, 15)),
    "m": ("--m", (15, 25, 35, 45)),
    "kernel": ("--kernel", KERNELS),
    "learned_alpha": ("--dmp-mode", ("learned_alpha",)),
    "goal_only": ("--dmp-mode", ("only_g",)),
    "critic_heads": ("--critic-heads", (1,)),
}
"""The ablations (the paper's Figure 5 and appendix): dimension -> (``rl train`` option, the
values tried); the default NDP is every dimension's reference."""


def default_value(task: str, dimension: str) -> Any:
    """The value of ``dimension`` in the default NDP on ``task`` (None: no option value)."""
    from ndp_il.rl.settings import DEFAULT_DMP, TASK_DMP

    return {"n_basis": TASK_DMP.get(task, DEFAULT_DMP)[0], "k": 5, "m": 35,
            "kernel": "gaussian"}.get(dimension)


@dataclass(frozen=True)
class RLRun:
    """One run of a grid: ``algo`` (with ``options``) and ``seed`` on ``task``.

    Attributes:
        task: The task.
        algo: ``ndp``, ``ppo-multi`` or ``ppo``.
        seed: The training seed.
        name: The run's folder name.
        group: What the run is compared as: the algorithm (compare), or
            ``<dimension>=<value>`` / :data:`DEFAULT_GROUP` (ablate).
        options: More ``rl train`` options (an ablation's one variation).
        dimensions: The ablation dimensions the run belongs to.
    """

    task: str
    algo: str
    seed: int
    name: str
    group: str
    options: tuple[str, ...] = ()
    dimensions: tuple[str, ...] = field(default=(), compare=False)


@dataclass
class RLGridSettings:
    """Everything a grid needs (the CLI's options).

    Args:
        out: The grid folder.
        study: ``compare`` or ``ablate``.
        steps: Environment steps per run.
        eval_every: Validation every this many steps.
        eval_episodes: Validation episodes.
        episodes: Final evaluation episodes.
        eval_seed: Seed of the first final evaluation episode.
        jobs: Steps (processes) at a time.
        hidden: Test-size ``rl train`` options (:data:`HIDDEN_OPTIONS` names: value).
    """

    out: Path
    study: str = "compare"
    steps: int = 1_000_000
    eval_every: int = 20_000
    eval_episodes: int = 20
    episodes: int = 100
    eval_seed: int = 1_000_000
    jobs: int = 2
    hidden: dict[str, int] = field(default_factory=dict)

    def recorded(self) -> dict[str, Any]:
        """The :data:`RESULT_SETTINGS` values of these settings."""
        values = {k: getattr(self, k) for k in ("study", "steps", "eval_every",
                                                "eval_episodes", "episodes", "eval_seed")}
        return {**values, **{k: self.hidden.get(k) for k in HIDDEN_OPTIONS}}


def _ordered(tasks) -> list[str]:
    return sorted(dict.fromkeys(tasks),
                  key=lambda t: COST_ORDER.index(t) if t in COST_ORDER else 0)


def plan_compare(tasks, algos, seeds) -> list[RLRun]:
    """The runs of ``rl compare``: tasks (slowest first) x seeds x algorithms."""
    return [RLRun(task, algo, int(seed), f"{algo}-seed{seed}", algo)
            for task in _ordered(tasks) for seed in seeds for algo in algos]


def plan_ablation(tasks, dimensions, seeds) -> list[RLRun]:
    """The runs of ``rl ablate``: per task and seed the default NDP and one run per variant.

    A variant whose value is the task's default (``N`` 6 on Push, ``k`` 5, ``m`` 35, the
    Gaussian kernel) is the default run itself, so no run is trained twice.

    Raises:
        NdpError: An unknown dimension.
    """
    unknown = [d for d in dimensions if d not in DIMENSIONS]
    if unknown:
        raise NdpError(f"unknown ablation dimension {unknown[0]!r}; choose from "
                       f"{', '.join(DIMENSIONS)}")
    runs = []
    for task in _ordered(tasks):
        for seed in seeds:
            runs.append(RLRun(task, "ndp", int(seed), f"ndp-seed{seed}", DEFAULT_GROUP,
                              dimensions=tuple(dimensions)))
            for dim in dimensions:
                option, values = DIMENSIONS[dim]
                for value in values:
                    if value == default_value(task, dim):
                        continue
                    runs.append(RLRun(task, "ndp", int(seed),
                                      f"ndp-{_variant(dim, value, '')}-seed{seed}",
                                      _variant(dim, value), (option, str(value)), (dim,)))
    return runs


# --------------------------------------------------------------------------- commands
def run_folder(s: RLGridSettings, run: RLRun) -> Path:
    """The run's ``rl train`` folder."""
    return Path(s.out) / run.task / run.name


def report_path(s: RLGridSettings, run: RLRun) -> Path:
    """The run's final evaluation report."""
    return Path(s.out) / run.task / f"{run.name}.eval.json"


def train_command(s: RLGridSettings, run: RLRun, resume: bool = False) -> list[str]:
    """``ndp-il`` arguments training ``run`` (a new run, or ``resume`` a stopped one)."""
    command = ["rl", "train", "--task", run.task, "--algo", run.algo, "--steps", str(s.steps),
               "--seed", str(run.seed), "--out", str(run_folder(s, run)),
               "--eval-every", str(s.eval_every), "--eval-episodes", str(s.eval_episodes),
               *run.options, "--no-progress"]
    for name, option in HIDDEN_OPTIONS.items():
        if s.hidden.get(name) is not None:
            command += [option, str(s.hidden[name])]
    return [*command, "--resume" if resume else "--overwrite"]


def eval_command(s: RLGridSettings, run: RLRun) -> list[str]:
    """``ndp-il`` arguments scoring ``run``'s final policy into its report."""
    return ["eval", "--checkpoint", str(run_folder(s, run)), "--episodes", str(s.episodes),
            "--seed", str(s.eval_seed), "--workers", "1", "--out", str(report_path(s, run))]


def check_grid_settings(s: RLGridSettings, record: bool) -> None:
    """Refuse settings that contradict the grid's recorded ones; record them on a new grid.

    Raises:
        NdpError: One line naming the first contradicting option.
    """
    out = Path(s.out)
    path, given = out / SETTINGS_FILE, s.recorded()
    if path.is_file():
        try:
            recorded = json.loads(path.read_text())
        except ValueError as err:
            raise NdpError(f"{path} is not valid JSON: {err}") from None
        for key, option in RESULT_SETTINGS.items():
            if recorded.get(key) != given[key]:
                if key == "study":
                    raise NdpError(f"{out} is an rl {recorded.get(key)} grid, not an rl "
                                   f"{given[key]} one: start a new --grid")
                raise NdpError(f"{option} {given[key]} contradicts the grid {out} (its results "
                               f"are for {key} {recorded.get(key)}, see {SETTINGS_FILE}): "
                               f"repeat its settings, or start a new --grid")
    elif record:
        out.mkdir(parents=True, exist_ok=True)
        write_text(path, json.dumps(given, indent=2) + "\n")


class RLGrid:
    """Runs the steps of a grid (module docstring), each at most once per output."""

    def __init__(self, settings: RLGridSettings) -> None:
        self.s = settings

    def step(self, run: RLRun) -> dict:
        """Train (or finish) and evaluate one run; its report."""
        report = report_path(self.s, run)
        if not report.is_file():
            folder, log = run_folder(self.s, run), report.parent / f"{run.name}.log"
            resume = (folder / "checkpoint" / "state.pkl").is_file()
            run_cli(train_command(self.s, run, resume=resume), log)
            run_cli(eval_command(self.s, run), log)
        return json.loads(report.read_text())

    def run(self, runs: list[RLRun], progress: bool = True) -> int:
        """Every run, ``jobs`` at a time; the number finished.

        A failing run is reported on one line and the others go on; the call then raises
        :class:`NdpError` naming how many failed (their logs say why).
        """
        bar = None
        if progress:
            from ndp_il.core.progress import progress_bar

            bar = progress_bar(total=len(runs), desc=f"rl {self.s.study} {Path(self.s.out).name}",
                               unit="run")
        failures: list[str] = []
        lock, began = threading.Lock(), time.perf_counter()
        with ThreadPoolExecutor(max(1, self.s.jobs)) as pool:
            futures = {pool.submit(self.step, run): run for run in runs}
            for future in as_completed(futures):
                run = futures[future]
                try:
                    future.result()
                except (NdpError, OSError) as err:
                    with lock:
                        failures.append(f"{run.task}/{run.name}: {err}")
                    print(f"failed: {run.task}/{run.name}: {err}", file=sys.stderr, flush=True)
                if bar is not None:
                    bar.set_postfix(elapsed=f"{time.perf_counter() - began:.0f}s", refresh=False)
                    bar.update(1)
        if bar is not None:
            bar.close()
        if failures:
            raise NdpError(f"{len(failures)} of {len(runs)} runs failed (first: {failures[0]})")
        return len(runs)


# --------------------------------------------------------------------------- results
def area_under_curve(steps: list[float], success: list[float]) -> float | None:
    """``1/T int v(t) dt`` by the trapezoid rule (None: fewer than two rows)."""
    if len(steps) < 2 or steps[-1] <= steps[0]:
        return None
    area = sum((steps[i + 1] - steps[i]) * (success[i + 1] + success[i]) / 2
               for i in range(len(steps) - 1))
    return float(area / (steps[-1] - steps[0]))


def run_row(s: RLGridSettings, run: RLRun, report: dict) -> dict:
    """One run of ``results.json``: its final score and validation curve.

    ``train_commits`` are the commits that trained it (a resumed run may span several),
    ``commit`` the one that evaluated it.
    """
    from ndp_il.rl.training import read_eval, training_commits

    curve = [(int(r["steps"]), float(r["success_rate"]))
             for r in read_eval(run_folder(s, run))]
    return {"task": run.task, "algo": run.algo, "seed": run.seed, "name": run.name,
            "group": run.group, "options": list(run.options),
            "dimensions": list(run.dimensions),
            "success_rate": report["success_rate"], "success_ci95": report["success_ci95"],
            "mean_return": report["mean_return"], "episodes": report["episodes"],
            "eval_seed": report["seed"], "steps": report.get("steps"),
            "curve_steps": [c[0] for c in curve], "curve_success": [c[1] for c in curve],
            "auc": area_under_curve([c[0] for c in curve], [c[1] for c in curve]),
            "train_commits": training_commits(run_folder(s, run)),
            "commit": (report.get("provenance") or {}).get("commit")}


def in_progress(s: RLGridSettings, missing: list[RLRun]) -> list[dict]:
    """How far each unfinished run got: the steps of its checkpoint (where a resume starts)."""
    from ndp_il.rl.training import checkpoint_steps

    found = []
    for run in missing:
        steps = checkpoint_steps(run_folder(s, run))
        if steps is not None:
            found.append({"run": f"{run.task}/{run.name}", "checkpoint_steps": steps,
                          "steps": s.steps})
    return found


def collect_rows(s: RLGridSettings, runs: list[RLRun]) -> tuple[list[dict], list[RLRun]]:
    """The finished runs' rows (reports on disk) and the runs still missing."""
    rows, missing = [], []
    for run in runs:
        path = report_path(s, run)
        if path.is_file():
            rows.append(run_row(s, run, json.loads(path.read_text())))
        else:
            missing.append(run)
    return rows, missing


def _stats(values: list[float]) -> dict[str, float | int]:
    import numpy as np

    array = np.asarray(values, dtype=float)
    return {"mean": float(array.mean()), "std": float(array.std()), "n": int(array.size)}


def summarise(rows: list[dict]) -> dict[str, dict[str, dict]]:
    """Per task and group: final success, AUC and the validation curve (mean, std, n).

    The curve is over the steps every seed of the group has a row at.
    """
    import numpy as np

    grouped: dict[str, dict[str, list[dict]]] = {}
    for row in rows:
        grouped.setdefault(row["task"], {}).setdefault(row["group"], []).append(row)
    summary: dict[str, dict[str, dict]] = {}
    for task, groups in grouped.items():
        for group, members in groups.items():
            steps = sorted(set.intersection(*(set(m["curve_steps"]) for m in members)))
            curves = np.asarray([[dict(zip(m["curve_steps"], m["curve_success"],
                                           strict=True))[t] for t in steps] for m in members],
                                dtype=float).reshape(len(members), len(steps))
            aucs = [m["auc"] for m in members if m["auc"] is not None]
            summary.setdefault(task, {})[group] = {
                "final": _stats([m["success_rate"] for m in members]),
                "auc": _stats(aucs) if aucs else None,
                "curve": {"steps": steps, "mean": curves.mean(axis=0).tolist(),
                          "std": curves.std(axis=0).tolist()},
                "seeds": sorted(m["seed"] for m in members)}
    return summary


def _cell(stats: dict | None) -> str:
    if stats is None:
        return "-"
    return f"{stats['mean']:.3f} +- {stats['std']:.3f} (n={stats['n']})"


def steps_label(steps: float, _position: int | None = None) -> str:
    """An axis tick in environment steps: ``0``, ``250k``, ``1.5M``."""
    if abs(steps) >= 1e6:
        return f"{steps / 1e6:.3g}M"
    return f"{steps / 1e3:.3g}k" if abs(steps) >= 1e3 else f"{steps:g}"


def plot_curves(summary: dict, groups: list[str], path: Path, title: str,
                labels: dict[str, str] | None = None) -> None:
    """Validation success against environment steps, mean +- std over seeds, a panel per task."""
    from matplotlib.figure import Figure

    tasks = [t for t in task_names() if t in summary]
    fig = Figure(figsize=(1.0 + 3.4 * max(1, len(tasks)), 3.4))
    axes = fig.subplots(1, max(1, len(tasks)), squeeze=False)[0]
    for ax, task in zip(axes, tasks, strict=False):
        for group in groups:
            cell = summary[task].get(group)
            if cell is None or not cell["curve"]["steps"]:
                continue
            import numpy as np

            t = np.asarray(cell["curve"]["steps"], float)
            mean, std = np.asarray(cell["curve"]["mean"]), np.asarray(cell["curve"]["std"])
            line = ax.plot(t, mean, label=(labels or {}).get(group, group))[0]
            ax.fill_between(t, np.clip(mean - std, 0, 1), np.clip(mean + std, 0, 1),
                            color=line.get_color(), alpha=0.2)
        ax.set(title=task, xlabel="environment steps", ylim=(-0.02, 1.02))
        ax.xaxis.set_major_formatter(steps_label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("validation success")
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save_png(fig, path, dpi=110)


def _header(s: RLGridSettings, rows: list[dict], missing: list[RLRun], total: int) -> list[str]:
    seeds = sorted({r["seed"] for r in rows})
    lines = [f"{s.steps} environment steps per run (every sub-step one), training seeds "
             f"{', '.join(map(str, seeds))}; final success on {s.episodes} evaluation "
             f"episodes (seeds {s.eval_seed}..{s.eval_seed + s.episodes - 1}); AUC = mean "
             f"validation success over training ({s.eval_episodes} validation episodes from "
             f"seed 2000000 every {s.eval_every} steps). Mean +- std over seeds (population "
             f"std)."]
    if missing:
        started = "; ".join(f"{r['run']} at {steps_label(r['checkpoint_steps'])} of "
                            f"{steps_label(r['steps'])} steps" for r in in_progress(s, missing))
        lines += ["", f"Partial: {len(rows)} of {total} runs finished" +
                  (f"; in progress (its last checkpoint): {started}." if started else ".")]
    return lines


def compare_markdown(s: RLGridSettings, rows: list[dict], missing: list[RLRun], total: int,
                     algos: list[str]) -> str:
    """``rl_table.md``: final success and AUC per task and algorithm."""
    summary = summarise(rows)
    tasks = [t for t in task_names() if t in summary]
    lines = ["# NDP vs PPO-multi vs PPO from scratch (the paper's RL comparison)", "",
             *_header(s, rows, missing, total)]
    for title, key in (("Final success rate", "final"), ("Area under the validation curve",
                                                         "auc")):
        lines += ["", f"## {title}", "", "| task | " +
                  " | ".join(ALGO_LABELS.get(a, a) for a in algos) + " |",
                  "|---|" + "---:|" * len(algos)]
        lines += [f"| {task} | " + " | ".join(_cell((summary[task].get(a) or {}).get(key))
                                               for a in algos) + " |" for task in tasks]
    return "\n".join(lines) + "\n"


def ablation_markdown(s: RLGridSettings, rows: list[dict], missing: list[RLRun], total: int,
                      dimensions: list[str]) -> str:
    """``rl_ablation.md``: per dimension, final success and AUC per task and value."""
    summary = summarise(rows)
    tasks = [t for t in task_names() if t in summary]
    lines = ["# NDP ablations (RL)", "", *_header(s, rows, missing, total)]
    for dim in dimensions:
        lines += ["", f"## {dim}", "", "| task | variant | final success | AUC |",
                  "|---|---|---:|---:|"]
        for task in tasks:
            for group in ablation_groups(dim):
                cell = summary[task].get(group)
                if cell is not None:
                    name = (f"default ({dim} {default_value(task, dim)})"
                            if group == DEFAULT_GROUP and default_value(task, dim) is not None
                            else group)
                    lines.append(f"| {task} | {name} | {_cell(cell['final'])} | "
                                 f"{_cell(cell['auc'])} |")
    return "\n".join(lines) + "\n"


def _variant(dimension: str, value: Any, between: str = "=") -> str:
    """A variant's group (``n_basis=10``; ``goal_only``: a dimension of one value) or name."""
    if len(DIMENSIONS[dimension][1]) == 1 and not isinstance(value, int):
        return dimension
    return f"{dimension}{between}{value}"


def ablation_groups(dimension: str) -> list[str]:
    """The groups drawn for ``dimension``: the default NDP, then each value tried."""
    return [DEFAULT_GROUP, *(_variant(dimension, v) for v in DIMENSIONS[dimension][1])]


def write_report(s: RLGridSettings, runs: list[RLRun], groups: list[str],
                 argv: list[str] | None = None) -> dict:
    """The grid's tables, curves and ``results.json`` from the reports on disk.

    ``groups``: the algorithms (compare) or the ablation dimensions (ablate).

    Raises:
        NdpError: No run is finished yet.
    """
    rows, missing = collect_rows(s, runs)
    if not rows:
        raise NdpError(f"no finished runs in {s.out}: run the grid first ({len(missing)} runs "
                       f"missing)")
    out, summary = Path(s.out), summarise(rows)
    partial = f" ({len(rows)} of {len(runs)} runs)" if missing else ""
    written = []
    if s.study == "compare":
        write_text(out / "rl_table.md", compare_markdown(s, rows, missing, len(runs), groups))
        plot_curves(summary, groups, out / "rl_curves.png", labels=ALGO_LABELS,
                    title=f"validation success, mean +- std over seeds{partial}")
        written = ["rl_table.md", "rl_curves.png"]
    else:
        write_text(out / "rl_ablation.md",
                   ablation_markdown(s, rows, missing, len(runs), groups))
        written = ["rl_ablation.md"]
        for dim in groups:
            plot_curves(summary, ablation_groups(dim), out / f"rl_ablate_{dim}.png",
                        title=f"NDP ablation: {dim}, mean +- std over seeds{partial}")
            written.append(f"rl_ablate_{dim}.png")
    results = {"settings": {k: str(v) if isinstance(v, Path) else v
                            for k, v in vars(s).items()},
               "runs": rows, "summary": summary,
               "finished": len(rows), "total": len(runs),
               "missing": [f"{r.task}/{r.name}" for r in missing],
               "in_progress": in_progress(s, missing),
               "provenance": provenance(argv),
               "commits": sorted({c for r in rows
                                  for c in [*r["train_commits"], r["commit"]] if c})}
    write_text(out / "results.json", json.dumps(results, indent=2))
    results["written"] = [*written, "results.json"]
    return results


# --------------------------------------------------------------------------- the plan
PLAN_FILES = ("stage1.txt", "stage2.txt", "run_line.sh", "slurm.sh")
"""What :func:`write_plan` writes: two stage files, Table 1's line runner, a submitter."""

_SLURM = """#!/usr/bin/env bash
# Submit the RL grid's plan as SLURM job arrays: stage 1 (one job per run: rl train, resumed
# where a checkpoint exists, then ndp-il eval), stage 2 (the report, after stage 1 ended).
# Add your sbatch options (partition, time, CPUs) to SBATCH.
set -euo pipefail
plan={plan}
SBATCH=${{SBATCH:-sbatch}}
one=$($SBATCH --parsable --array=1-{n1} "$plan/run_line.sh" "$plan/stage1.txt")
$SBATCH --dependency=afterany:$one "$plan/run_line.sh" "$plan/stage2.txt" 1
"""


def plan_stages(s: RLGridSettings, runs: list[RLRun], report_args: list[str],
                ) -> tuple[list[str], list[str]]:
    """The grid as independent shell lines: one per run (stage 1), then the report (stage 2).

    A line whose report exists does nothing; a run with a checkpoint is resumed, so a stage
    can be rerun after a stop. Stage 2 is the grid's command with ``report_args`` and
    ``--no-run``.
    """
    q = shlex.quote
    stage1 = []
    for run in runs:
        folder, report = run_folder(s, run), report_path(s, run)
        log = report.parent / f"{run.name}.log"
        state = folder / "checkpoint" / "state.pkl"
        train = (f"if [ -f {q(str(state))} ]; then {shell_line(train_command(s, run, True), log)}; "
                 f"else {shell_line(train_command(s, run), log)}; fi")
        stage1.append(f"[ -f {q(str(report))} ] || (mkdir -p {q(str(folder.parent))} && "
                      f"({train}) && {shell_line(eval_command(s, run), log)})")
    return stage1, [shlex.join(["ndp-il", *report_args, "--no-run"])]


def write_plan(s: RLGridSettings, runs: list[RLRun], report_args: list[str], folder: Path,
               final: Path) -> tuple[list[str], list[str]]:
    """Write :data:`PLAN_FILES` into ``folder`` (the temporary folder that becomes ``final``)."""
    stages = plan_stages(s, runs, report_args)
    for name, lines in zip(PLAN_FILES[:2], stages, strict=True):
        (folder / name).write_text("\n".join(lines) + "\n")
    scripts = {"run_line.sh": RUN_LINE_SCRIPT,
               "slurm.sh": _SLURM.format(plan=shlex.quote(str(final.resolve())),
                                         n1=len(stages[0]))}
    for name, text in scripts.items():
        (folder / name).write_text(text)
        (folder / name).chmod(0o755)
    return stages
