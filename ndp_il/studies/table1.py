"""The robot imitation study (the paper's Table 1): collect, train, evaluate, report; resumable.

Notation: ``s`` observation, ``a`` action; a *run* is one model trained with one training
seed on one task's demonstrations; its success rate is over ``episodes`` evaluation episodes,
episode ``i`` resetting with seed ``eval_seed + i`` (the same seeds for every run and for the
expert, and disjoint from the demonstrations' seeds, which evaluation checks).

Steps, each skipped when its output exists, so a grid that stops anywhere (a killed session)
continues where it stopped and a finished run is never redone:

1. demonstrations ``<demos>/<task>``: ``ndp-il collect --task TASK --episodes 100 --seed 0
   --only-success``. Failed expert episodes are dropped: behaviour cloning copies what it is
   shown, and a failed throw or push is not a behaviour to copy; the dataset's card keeps the
   attempts and the expert's success rate on them;
2. the shipped expert on the evaluation seeds (``expert.eval.json``, and with
   ``noise_scale`` ``expert.noise<s>.eval.json``);
3. per run: ``ndp-il train`` (resumed when a checkpoint stopped early), then ``ndp-il eval``
   (``<run>.eval.json``);
4. MP4s of the first ``videos`` evaluation episodes of each model's first seed
   (``videos/<task>/<model>/``).

Every step is a ``python -m ndp_il.cli`` subprocess with one torch thread and one evaluation
worker, ``jobs`` of them at a time (a thread pool waits on them), so tasks run in parallel
processes and a crash of one run leaves the others going; each step's output is written to a
temporary path and renamed, so a killed step leaves nothing half-written.

Folder layout of ``out``::

    <task>/<model>-seed<s>/            checkpoint (config.json, model.safetensors, ...)
    <task>/<model>-seed<s>.eval.json   its evaluation report (.noise2.eval.json: robustness)
    <task>/<model>-seed<s>.log         the subprocesses' output
    <task>/expert.eval.json            the expert on the same seeds
    videos/<task>/<model>/episode_<seed>.mp4
    table1.md  table1.png  results.json
"""

from __future__ import annotations

import json
import os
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
from ndp_il.envs.registry import TASK_SPECS, TASKS, task_names, task_spec
from ndp_il.studies.study_steps import (
    RUN_LINE_SCRIPT,
    run_cli,
    save_png,
    shell_line,
    write_text,
)

MODELS = ("mlp", "ndp", "cnn-dmp")
MODEL_LABELS = {"mlp": "NN (mlp)", "ndp": "NDP", "cnn-dmp": "CNN-DMP", "cnn": "CNN",
                "expert": "expert"}
PAPER = {task: TASK_SPECS[task].paper for task in TASKS}
"""The paper's Table 1: per task ``((NN mean, std), (NDP mean, std))`` over its seeds (from
each :attr:`~ndp_il.envs.registry.TaskSpec.paper`)."""
COST_ORDER = ("push", "soccer", "faucet", "throw", "pick")
"""Tasks from the slowest to evaluate (500-step Meta-World episodes) to the fastest: the grid
starts the long runs first, so that the two job slots finish together."""


@dataclass(frozen=True)
class Run:
    """One training run of the grid: ``model`` with ``seed`` on ``task``'s demonstrations."""

    task: str
    model: str
    seed: int
    name: str
    model_config: dict = field(default_factory=dict, hash=False, compare=False)
    train_args: tuple[str, ...] = field(default=(), hash=False, compare=False)
    """More ``ndp-il train`` options of this run (``("--previous-actions", "labels")``)."""


@dataclass
class StudySettings:
    """Everything a grid needs (the CLI's and the tools' options).

    Args:
        out: folder of the grid (layout in the module docstring).
        demos: folder of ``<task>`` datasets (collected there when missing).
        demo_episodes: demonstrations collected per task.
        demo_seed: seed of the first collected episode.
        episodes: evaluation episodes per run.
        eval_seed: seed of the first evaluation episode.
        epochs: training epochs per run.
        batch_size: training batch size.
        jobs: steps running at a time (one process each).
        videos: MP4s per task and model (0: none).
        noise_scale: start-position noise of the evaluation (1: the task; 2: robustness).
        stop_at_success: end Meta-World evaluation episodes at their first success (the
            same success rates, several times faster; returns then stop there).
        previous_actions: ``ndp-il train --previous-actions`` of every run (``executed``, the
            default, is not passed, so the commands of existing grids stay as they were).
    """

    out: Path
    demos: Path = Path("datasets/demos")
    demo_episodes: int = 100
    demo_seed: int = 0
    episodes: int = 100
    eval_seed: int = 1_000_000
    epochs: int = 71
    batch_size: int = 100
    jobs: int = 2
    videos: int = 2
    noise_scale: float = 1.0
    stop_at_success: bool = False
    previous_actions: str = "executed"

    @property
    def suffix(self) -> str:
        """``.eval.json``, or ``.noise<s>.eval.json`` for another start distribution."""
        return ".eval.json" if self.noise_scale == 1.0 else f".noise{self.noise_scale:g}.eval.json"


def plan_runs(tasks, models, seeds, k_values: dict[str, list[int]] | None = None) -> list[Run]:
    """The runs of a grid, slowest tasks first.

    Args:
        tasks: task names.
        models: model names (``ndp``, ``mlp``, ``cnn-dmp``, ``cnn``).
        seeds: training seeds.
        k_values: per task NDP replanning horizons to sweep instead of the models (runs
            ``ndp-k<k>-seed<s>``).
    """
    order = sorted(tasks, key=lambda t: COST_ORDER.index(t) if t in COST_ORDER else 0)
    runs = []
    for task in order:
        for seed in seeds:
            if k_values is not None:
                runs += [Run(task, "ndp", seed, f"ndp-k{k}-seed{seed}", {"k": int(k)})
                         for k in k_values[task]]
            else:
                runs += [Run(task, model, seed, f"{model}-seed{seed}") for model in models]
    return runs


class _SkippedError(NdpError):
    """A step not tried because a step it needs failed (counted once, as that failure)."""


SETTINGS_FILE = "grid.json"
RESULT_SETTINGS = {"demos": "--demos", "demo_episodes": "--demo-episodes", "demo_seed": "--seed",
                   "episodes": "--episodes", "eval_seed": "--eval-seed", "epochs": "--epochs",
                   "batch_size": "--batch-size"}
"""The settings a grid's results depend on, with their ``ndp-il report`` options: recorded in
``grid.json`` by its first run and required of every later one (other values would label old
figures with new settings)."""


def check_grid_settings(settings: StudySettings, record: bool) -> None:
    """Refuse settings that contradict the grid's recorded ones; record them on a new grid.

    Raises:
        NdpError: one line naming the first contradicting option.
    """
    out = Path(settings.out)
    given = {k: getattr(settings, k) for k in RESULT_SETTINGS}
    given["demos"] = os.path.realpath(given["demos"])
    path = out / SETTINGS_FILE
    recorded = None
    if path.is_file():
        try:
            recorded = json.loads(path.read_text())
        except ValueError as err:
            raise NdpError(f"{path} is not valid JSON: {err}") from None
    elif (out / "results.json").is_file():  # a grid from before grid.json
        try:
            recorded = {k: v for k, v in json.loads((out / "results.json").read_text())
                        .get("settings", {}).items() if k in RESULT_SETTINGS}
            if "demos" in recorded:
                recorded["demos"] = os.path.realpath(recorded["demos"])
        except ValueError:
            recorded = None
    if recorded is not None:
        for key, option in RESULT_SETTINGS.items():
            if key in recorded and recorded[key] != given[key]:
                raise NdpError(f"{option} {given[key]} contradicts the grid {out} (its results "
                               f"are for {key} {recorded[key]}, see {SETTINGS_FILE}): repeat its "
                               f"settings, or start a new --grid")
    if record and not path.is_file():
        out.mkdir(parents=True, exist_ok=True)
        write_text(path, json.dumps(given, indent=2) + "\n")


def check_demos(s: StudySettings, path: Path, task: str) -> None:
    """Refuse ``path`` as the grid's demonstrations of ``task``, in one line.

    What the dataset is comes first (digit-writing data, another task's demonstrations,
    features that are not the task's: :func:`ndp_il.data.robot_dataset.check_demonstrations`),
    then how it was collected (episodes, first seed, only-success: the grid's settings).
    """
    from ndp_il.data.robot_dataset import check_demonstrations

    check_demonstrations(path, task, remedy="use another --demos folder")
    try:
        meta = json.loads((path / "meta" / "ndp_il.json").read_text())
        total = int(json.loads((path / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        raise NdpError(f"{path} is not a dataset collected by ndp-il collect") from None
    wanted = (s.demo_episodes, s.demo_seed, True)
    found = (total, meta.get("seed"), bool(meta.get("only_success")))
    if found != wanted:
        raise NdpError(f"{path} holds {total} episodes from seed {meta.get('seed')} "
                       f"(only-success {'on' if found[2] else 'off'}), but the grid asks "
                       f"for {s.demo_episodes} from seed {s.demo_seed} "
                       f"(only-success on): use another --demos folder")


def check_existing_demos(s: StudySettings, tasks: list[str]) -> None:
    """:func:`check_demos` for every task whose demonstrations exist, before any run starts."""
    for task in tasks:
        path = Path(s.demos) / task
        if (path / "meta" / "info.json").is_file():
            check_demos(s, path, task)


def collect_command(s: StudySettings, task: str) -> list[str]:
    """``ndp-il`` arguments collecting ``task``'s demonstrations into ``<demos>/<task>``."""
    return ["collect", "--task", task, "--episodes", str(s.demo_episodes), "--seed",
            str(s.demo_seed), "--only-success", "--out", str(Path(s.demos) / task)]


def expert_command(s: StudySettings, task: str) -> list[str]:
    """``ndp-il`` arguments scoring the task's expert on the evaluation seeds."""
    return ["expert", "eval", "--task", task, "--episodes", str(s.episodes), "--seed",
            str(s.eval_seed), "--noise-scale", f"{s.noise_scale:g}", "--out",
            str(Path(s.out) / task / f"expert{s.suffix}")]


def train_command(s: StudySettings, run: Run, resume: bool = False) -> list[str]:
    """``ndp-il`` arguments training ``run`` (a new run, or ``resume`` an unfinished one)."""
    command = ["train", "--model", run.model, "--dataset", str(Path(s.demos) / run.task),
               "--out", str(Path(s.out) / run.task / run.name), "--seed", str(run.seed),
               "--epochs", str(s.epochs)]
    if resume:
        return [*command, "--resume"]
    command += ["--overwrite", "--batch-size", str(s.batch_size)]
    if run.model_config:
        command += ["--model-config", json.dumps(run.model_config)]
    if s.previous_actions != "executed":
        command += ["--previous-actions", s.previous_actions]
    return [*command, *run.train_args]


def eval_command(s: StudySettings, run: Run) -> list[str]:
    """``ndp-il`` arguments evaluating ``run``'s checkpoint into its report."""
    folder = Path(s.out) / run.task / run.name
    return ["eval", "--checkpoint", str(folder), "--episodes", str(s.episodes), "--seed",
            str(s.eval_seed), "--workers", "1", "--noise-scale", f"{s.noise_scale:g}",
            "--out", str(folder.parent / f"{run.name}{s.suffix}"),
            *(["--stop-at-success"] if s.stop_at_success else [])]


class Grid:
    """Runs the steps of a study (module docstring), each at most once per output."""

    def __init__(self, settings: StudySettings) -> None:
        self.s = settings
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()
        self._failed: set[str] = set()

    def _lock(self, key: str) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(key, threading.Lock())

    def dataset(self, task: str) -> Path:
        """The task's demonstrations, collected first when missing (once per task)."""
        path = Path(self.s.demos) / task
        with self._lock(f"collect:{task}"):
            if not (path / "meta" / "info.json").is_file():
                run_cli(collect_command(self.s, task), Path(self.s.out) / task / "collect.log")
            self._check_demos(path)
        return path

    def _check_demos(self, path: Path) -> None:
        """Refuse demonstrations collected with other settings than the grid's."""
        check_demos(self.s, path, path.name)

    def expert(self, task: str) -> dict:
        """The shipped expert's report on the evaluation seeds."""
        report = Path(self.s.out) / task / f"expert{self.s.suffix}"
        if not report.is_file():
            run_cli(expert_command(self.s, task), report.with_suffix("").with_suffix(".log"))
        return json.loads(report.read_text())

    def train(self, run: Run) -> Path:
        """Train (or finish training) one run; return its checkpoint folder."""
        folder = Path(self.s.out) / run.task / run.name
        config = folder / "config.json"
        done = int(json.loads(config.read_text()).get("epoch", 0)) if config.is_file() else 0
        if done >= self.s.epochs:
            return folder
        self.dataset(run.task)
        run_cli(train_command(self.s, run, resume=done > 0), folder.with_suffix(".log"))
        return folder

    def evaluate(self, run: Run) -> dict:
        """Train if needed, then evaluate one run on the evaluation seeds; its report."""
        folder = Path(self.s.out) / run.task / run.name
        report = folder.parent / f"{run.name}{self.s.suffix}"
        key = f"run:{run.task}/{run.name}"
        with self._lock(key):
            if key in self._failed:
                raise _SkippedError(f"skipped: {run.task}/{run.name} failed")
            if not report.is_file():
                try:
                    self._train_and_eval(run, folder, report)
                except NdpError:
                    self._failed.add(key)
                    raise
        return json.loads(report.read_text())

    def _train_and_eval(self, run: Run, folder: Path, report: Path) -> None:
        self.train(run)
        run_cli(eval_command(self.s, run), folder.with_suffix(".log"))

    def video(self, run: Run) -> Path | None:
        """MP4s of the first ``videos`` evaluation episodes of ``run`` (None: none asked)."""
        if self.s.videos < 1:
            return None
        folder = Path(self.s.out) / "videos" / run.task / run.model
        if not folder.is_dir():
            run_cli(["eval", "--checkpoint", str(Path(self.s.out) / run.task / run.name),
                  "--episodes", str(self.s.videos), "--seed", str(self.s.eval_seed),
                  "--workers", "1", "--noise-scale", f"{self.s.noise_scale:g}",
                  "--video", str(folder), "--video-episodes", str(self.s.videos)],
                 folder.parent / f"{run.model}.video.log")
        return folder

    def run(self, runs: list[Run], experts: bool = True, videos: bool = True,
            progress: bool = True) -> tuple[list[dict], list[dict]]:
        """Every step of ``runs``, ``jobs`` at a time; (run rows, expert reports).

        A failing step is reported on one line and the others go on; the call then raises
        :class:`NdpError` naming how many failed (their logs say why).
        """
        tasks = list(dict.fromkeys(r.task for r in runs))
        first_seed = {(r.task, r.model): r for r in reversed(runs)}
        steps: list[tuple[str, Any]] = [("run", r) for r in runs]
        if experts:
            steps += [("expert", t) for t in tasks]
        if videos and self.s.noise_scale == 1.0:
            steps += [("video", r) for r in first_seed.values()]
        bar = None
        if progress:
            from ndp_il.core.progress import progress_bar

            bar = progress_bar(total=len(steps), desc=f"study {Path(self.s.out).name}",
                               unit="step")
        rows, expert_reports, failures, skipped = [], [], [], 0
        began = time.perf_counter()
        with ThreadPoolExecutor(max(1, self.s.jobs)) as pool:
            futures = {pool.submit(self._step, kind, item): (kind, item) for kind, item in steps}
            for future in as_completed(futures):
                kind, item = futures[future]
                try:
                    result = future.result()
                except _SkippedError:
                    skipped += 1
                except (NdpError, OSError) as err:
                    failures.append(f"{kind} {item}: {err}")
                    print(f"failed: {kind} {item}: {err}", file=sys.stderr, flush=True)
                else:
                    if kind == "run":
                        rows.append(row_of(item, result))
                    elif kind == "expert":
                        expert_reports.append(result)
                if bar is not None:  # the postfix first: a log's line shows it with the count
                    bar.set_postfix(elapsed=f"{time.perf_counter() - began:.0f}s",
                                    refresh=False)
                    bar.update(1)
        if bar is not None:
            bar.close()
        if failures:
            after = f", {skipped} skipped after them" if skipped else ""
            raise NdpError(f"{len(failures)} of {len(steps)} study steps failed{after} (first: "
                           f"{failures[0]})")
        return rows, expert_reports

    def _step(self, kind: str, item: Any) -> Any:
        if kind == "run":
            return self.evaluate(item)
        if kind == "expert":
            return self.expert(item)
        self.evaluate(item)  # the video of a run comes after its evaluation
        return self.video(item)


def row_of(run: Run, report: dict) -> dict:
    """One line of ``results.json``: the run and its evaluation figures."""
    return {"task": run.task, "model": run.model, "seed": run.seed, "name": run.name,
            **({"k": run.model_config["k"]} if "k" in run.model_config else {}),
            "success_rate": report["success_rate"], "success_ci95": report["success_ci95"],
            "mean_return": report["mean_return"], "episodes": report["episodes"],
            "eval_seed": report["seed"], "noise_scale": report.get("noise_scale", 1.0),
            "commit": (report.get("provenance") or {}).get("commit")}


def summarise(rows: list[dict], key: str = "model") -> dict[str, dict[str, dict]]:
    """Per task and ``key`` value: mean, std (over seeds, population) and n of success."""
    import numpy as np

    table: dict[str, dict[str, dict]] = {}
    for row in rows:
        table.setdefault(row["task"], {}).setdefault(str(row[key]), {"rates": []})
        table[row["task"]][str(row[key])]["rates"].append(row["success_rate"])
    for groups in table.values():
        for cell in groups.values():
            rates = np.asarray(cell["rates"], dtype=float)
            cell.update(mean=float(rates.mean()), std=float(rates.std()), n=int(rates.size))
    return table


def targets(summary: dict, experts: dict[str, float]) -> dict[str, Any]:
    """The issue's three targets on the seed means (NDP vs the paper's NDP, NN, the expert).

    A target is ``None`` (not decided) until all five tasks have their figures; tasks that
    are not in the paper do not count.
    """
    tasks = [t for t in TASKS if t in summary]
    complete = all("ndp" in summary[t] and "mlp" in summary[t] and t in experts for t in tasks)
    ndp = {t: summary[t]["ndp"]["mean"] for t in tasks if "ndp" in summary[t]}
    beats_paper = {t: ndp[t] >= PAPER[t][1][0] for t in ndp}
    beats_nn = {t: ndp[t] >= summary[t]["mlp"]["mean"] for t in ndp if "mlp" in summary[t]}
    near_expert = {t: experts[t] - ndp[t] <= 0.1 for t in ndp if t in experts}
    complete = complete and len(tasks) == len(TASKS)
    met = {"NDP >= the paper's NDP on every task": all(beats_paper.values()),
           "NDP >= NN on >= 4 of 5": sum(beats_nn.values()) >= 4,
           "NDP within 0.1 of the expert on >= 3 of 5": sum(near_expert.values()) >= 3}
    return {"ndp_ge_paper_ndp": beats_paper, "ndp_ge_nn": beats_nn,
            "ndp_within_0.1_of_expert": near_expert,
            "met": {k: (v if complete else None) for k, v in met.items()}}


def _cell(cell: dict | None) -> str:
    if cell is None:
        return "-"
    return f"{cell['mean']:.3f} +- {cell['std']:.3f} (n={cell['n']})"


def table1_markdown(rows: list[dict], experts: dict[str, float], settings: StudySettings,
                    models: list[str]) -> str:
    """``table1.md``: mean +- std over seeds per task and model, the expert, the paper."""
    summary = summarise(rows)
    tasks = [t for t in task_names() if t in summary]
    seeds = sorted({r["seed"] for r in rows})
    lines = [f"# Table 1: behaviour cloning success rate "
             f"(noise scale {settings.noise_scale:g})" if settings.noise_scale != 1.0 else
             "# Table 1: behaviour cloning success rate", "",
             f"{settings.demo_episodes} expert demonstrations per task (failed episodes "
             f"dropped), training seeds {', '.join(map(str, seeds))}, each checkpoint on the "
             f"same {settings.episodes} evaluation episodes (seeds {settings.eval_seed}.."
             f"{settings.eval_seed + settings.episodes - 1}). Mean +- std over seeds "
             "(population std); the expert is the shipped PPO policy on the same seeds.", "",
             "| task | expert | " + " | ".join(MODEL_LABELS.get(m, m) for m in models) +
             " | paper NN | paper NDP |",
             "|---|---:|" + "---:|" * (len(models) + 2)]
    for task in tasks:
        expert = f"{experts[task]:.2f}" if task in experts else "-"
        paper = task_spec(task).paper
        paper_cells = ("- | -" if paper is None else
                       f"{paper[0][0]:.3f} +- {paper[0][1]:.3f} | "
                       f"{paper[1][0]:.3f} +- {paper[1][1]:.3f}")
        lines.append(f"| {task} | {expert} | " +
                     " | ".join(_cell(summary[task].get(m)) for m in models) +
                     f" | {paper_cells} |")
    if "ndp" in models and "mlp" in models and settings.noise_scale == 1.0:
        checked = targets(summary, experts)
        lines += ["", "Targets (seed means):"]
        lines += [f"- {name}: {'not decided yet' if ok is None else 'met' if ok else 'missed'}"
                  for name, ok in checked["met"].items()]
        misses = [t for t, ok in checked["ndp_ge_paper_ndp"].items() if not ok]
        if misses:
            lines.append(f"- below the paper's NDP: {', '.join(misses)}")
    return "\n".join(lines) + "\n"


def plot_bars(summary: dict, groups: list[str], path: Path, title: str,
              experts: dict[str, float] | None = None, paper: bool = False,
              labels: dict[str, str] | None = None) -> None:
    """Grouped bars (mean, with std over seeds as error bars) per task; expert / paper marks."""
    import numpy as np
    from matplotlib.figure import Figure

    tasks = [t for t in task_names() if t in summary]
    fig = Figure(figsize=(2.2 + 1.8 * len(tasks), 3.8))
    ax = fig.subplots()
    width = 0.8 / max(1, len(groups))
    x = np.arange(len(tasks))
    for j, group in enumerate(groups):
        cells = [summary[t].get(group) for t in tasks]
        means = [c["mean"] if c else 0.0 for c in cells]
        stds = [c["std"] if c else 0.0 for c in cells]
        ax.bar(x + (j - (len(groups) - 1) / 2) * width, means, width, yerr=stds, capsize=3,
               label=(labels or MODEL_LABELS).get(group, group))
    if experts:
        ax.scatter([i for i, t in enumerate(tasks) if t in experts],
                   [experts[t] for t in tasks if t in experts], marker="_", s=900, c="k",
                   label="expert", zorder=3)
    if paper:
        for index, (model, marker, name) in enumerate((("mlp", "o", "paper NN"),
                                                       ("ndp", "D", "paper NDP"))):
            j = groups.index(model) if model in groups else index
            offset = (j - (len(groups) - 1) / 2) * width  # on our bar of the same model
            shown = [i for i, t in enumerate(tasks) if task_spec(t).paper is not None]
            ax.scatter(x[shown] + offset, [task_spec(tasks[i]).paper[index][0] for i in shown],
                       marker=marker, facecolors="none", edgecolors="k", label=name, zorder=4)
    ax.set_xticks(x, tasks)
    ax.set(ylabel="success rate", ylim=(0, 1.1), title=title)
    ax.legend(fontsize=7, ncol=8, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    fig.tight_layout()
    save_png(fig, path, dpi=110)


def collect_rows(settings: StudySettings, runs: list[Run]) -> tuple[list[dict], list[Run]]:
    """The finished runs' rows (reports on disk) and the runs still missing."""
    rows, missing = [], []
    for run in runs:
        report = Path(settings.out) / run.task / f"{run.name}{settings.suffix}"
        if report.is_file():
            rows.append(row_of(run, json.loads(report.read_text())))
        else:
            missing.append(run)
    return rows, missing


def expert_rates(settings: StudySettings, tasks) -> dict[str, float]:
    """The expert's success rate per task, from the reports on disk."""
    rates = {}
    for task in tasks:
        report = Path(settings.out) / task / f"expert{settings.suffix}"
        if report.is_file():
            rates[task] = float(json.loads(report.read_text())["success_rate"])
    return rates


def write_report(settings: StudySettings, runs: list[Run], models: list[str],
                 argv: list[str] | None = None) -> dict:
    """``table1.md``, ``table1.png`` and ``results.json`` from the reports on disk.

    ``results.json`` names the command (``ndp-il`` with ``argv``), the machine and the commit
    it was written at, and each run the commit its evaluation ran at (``commits``: them all).
    """
    rows, missing = collect_rows(settings, runs)
    if not rows:
        raise NdpError(f"no finished runs in {settings.out}: run the grid first "
                       f"({len(missing)} runs missing)")
    tasks = list(dict.fromkeys(r.task for r in runs))
    experts = expert_rates(settings, tasks)
    summary = summarise(rows)
    stem = "table1" if settings.noise_scale == 1.0 else f"table1_noise{settings.noise_scale:g}"
    out = Path(settings.out)
    write_text(out / f"{stem}.md", table1_markdown(rows, experts, settings, models))
    plot_bars(summary, models, out / f"{stem}.png", experts=experts,
              paper=settings.noise_scale == 1.0,
              title=f"behaviour cloning from {settings.demo_episodes} demonstrations "
                    f"(mean +- std over seeds)")
    results = {"settings": {k: str(v) if isinstance(v, Path) else v
                            for k, v in vars(settings).items()},
               "runs": rows, "experts": experts, "summary": summary,
               "paper": {t: {"nn": PAPER[t][0], "ndp": PAPER[t][1]} for t in tasks
                         if t in PAPER},
               "missing": [f"{r.task}/{r.name}" for r in missing],
               "provenance": provenance(argv),
               "commits": sorted({r["commit"] for r in rows if r["commit"]})}
    if "ndp" in models and "mlp" in models:
        results["targets"] = targets(summary, experts)
    write_text(out / f"{stem.replace('table1', 'results')}.json", json.dumps(results, indent=2))
    return results


PLAN_FILES = ("stage1.txt", "stage2.txt", "stage3.txt", "run_line.sh", "slurm.sh")
"""What :func:`write_plan` writes: three stage files, a line runner and a SLURM submitter."""

_SLURM = """#!/usr/bin/env bash
# Submit the grid's plan as SLURM job arrays: stage 1 (demonstrations and the expert's scores,
# one job per task), stage 2 (one job per training run, after stage 1 succeeded), stage 3 (the
# report, after stage 2 ended). Add your sbatch options (partition, time, CPUs) to SBATCH.
set -euo pipefail
plan={plan}
SBATCH=${{SBATCH:-sbatch}}
one=$($SBATCH --parsable --array=1-{n1} "$plan/run_line.sh" "$plan/stage1.txt")
two=$($SBATCH --parsable --array=1-{n2} --dependency=afterok:$one \\
      "$plan/run_line.sh" "$plan/stage2.txt")
$SBATCH --dependency=afterany:$two "$plan/run_line.sh" "$plan/stage3.txt" 1
"""


def plan_stages(s: StudySettings, runs: list[Run], report_args: list[str],
                ) -> tuple[list[str], list[str], list[str]]:
    """The grid as independent shell lines, in three stages that run one after the other.

    Stage 1 has a line per task (collect the demonstrations, score the expert), stage 2 a line
    per run (train, evaluate); within a stage every line runs on its own, on any machine that
    shares the grid and demonstrations folders. A line whose output exists does nothing, so a
    stage can be rerun. Stage 3 is ``ndp-il report`` with ``report_args``: it finds the
    finished runs, does what is missing (the videos) and writes the tables.
    """
    out, q = Path(s.out), shlex.quote
    stage1 = []
    for task in dict.fromkeys(r.task for r in runs):
        info = Path(s.demos) / task / "meta" / "info.json"
        expert = out / task / f"expert{s.suffix}"
        collect = shell_line(collect_command(s, task), out / task / "collect.log")
        score = shell_line(expert_command(s, task), expert.with_suffix("").with_suffix(".log"))
        stage1.append(f"mkdir -p {q(str(out / task))} && ([ -f {q(str(info))} ] || {collect}) "
                      f"&& ([ -f {q(str(expert))} ] || {score})")
    stage2 = []
    for run in runs:
        folder = out / run.task / run.name
        report = folder.parent / f"{run.name}{s.suffix}"
        log = folder.with_suffix(".log")
        stage2.append(f"[ -f {q(str(report))} ] || ({shell_line(train_command(s, run), log)} && "
                      f"{shell_line(eval_command(s, run), log)})")
    return stage1, stage2, [shlex.join(["ndp-il", "report", *report_args])]


def write_plan(s: StudySettings, runs: list[Run], report_args: list[str], folder: Path,
               final: Path) -> tuple[list[str], list[str], list[str]]:
    """Write :data:`PLAN_FILES` into ``folder`` (the temporary folder that becomes ``final``).

    Returns:
        The three stages (:func:`plan_stages`).
    """
    stages = plan_stages(s, runs, report_args)
    for name, lines in zip(PLAN_FILES[:3], stages, strict=True):
        (folder / name).write_text("\n".join(lines) + "\n")
    final = final.resolve()
    scripts = {"run_line.sh": RUN_LINE_SCRIPT,
               "slurm.sh": _SLURM.format(plan=shlex.quote(str(final)), n1=len(stages[0]),
                                         n2=len(stages[1]))}
    for name, text in scripts.items():
        (folder / name).write_text(text)
        (folder / name).chmod(0o755)
    return stages
