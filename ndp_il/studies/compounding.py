"""Behaviour cloning against its two remedies for compounding error: DART and DAgger.

Notation: ``s`` observation, ``a`` action; ``S`` DART's noise scale (per action entry, in the
action's units); ``D`` DAgger's expert demonstrations, ``R`` its rounds after round 0, ``E``
its rollouts per round. A *run* is one model (``mlp``, ``ndp``) trained with one training seed
on one task; its success is over the same evaluation episodes as Table 1 (seeds from
1,000,000), and every choice is made on *validation* episodes (seeds from 2,000,000).

Per task and model, training seeds ``0 .. n-1``:

- **bc**: Table 1's behaviour cloning (:class:`~ndp_il.studies.table1.Grid` in ``bc/``): the
  100 successful expert demonstrations of ``<demos>/<task>``;
- **dart**: for each candidate ``S``, 100 successful episodes collected with
  ``ndp-il collect --action-noise S`` (the same seeds as the demonstrations; labels the
  expert's clean actions); the seed-0 run of each ``S`` is scored on the validation episodes,
  the ``S`` with the highest validation success (ties: the smaller ``S``) is the model's
  choice on the task, and its runs are scored on the evaluation episodes;
- **dagger**: ``ndp-il dagger`` with ``D + R E`` episodes in all (Table 1's 100, so the same
  number of expert-labelled steps where episodes have a fixed length), its last round scored
  on the evaluation episodes; on the curve tasks every round is, for the curve of success
  against expert-labelled steps.

``previous_actions`` (``ndp-il train --previous-actions``) picks what the DART and DAgger runs
condition on before each step: the executed actions (the default) or the labels; a study of
``labels`` may read and extend another study's DART datasets (``dart_datasets``) rather than
collect them again, since the datasets do not depend on it.

Every step is an ``ndp-il`` subprocess with one torch thread (``jobs`` at a time), skipped when
its output exists, so a study that stops anywhere continues where it stopped. Meta-World
evaluation episodes end at their first success (the same success rates, several times
faster).

Folder layout of ``out``::

    bc/<task>/<model>-seed<s>[.eval.json]        Table 1's runs, and bc/<task>/expert.eval.json
    dart/datasets/noise<S>/<task>/               the DART datasets (or dart_datasets/...)
    dart/noise<S>/<task>/<model>-seed<s>[.eval.json|.validation.json]
    dagger/<task>/<model>-seed<s>/               ndp-il dagger's folder (round_NNN/, dagger.json)
    dagger/<task>/<model>-seed<s>.round<k>.eval.json
    compounding.md  results.json  compounding_<task>.png
"""

from __future__ import annotations

import json
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ndp_il.core.errors import NdpError
from ndp_il.core.provenance import provenance
from ndp_il.studies.study_steps import run_cli, save_png, write_text
from ndp_il.studies.table1 import (
    MODEL_LABELS,
    Grid,
    Run,
    StudySettings,
    collect_command,
)
from ndp_il.training.config import PREVIOUS_ACTIONS

VALIDATION_SEED = 2_000_000
METHODS = ("bc", "dart", "dagger")
METHOD_LABELS = {"bc": "BC", "dart": "DART", "dagger": "DAgger"}
UNUSABLE = "unusable.json"
DART_ATTEMPTS = 5
"""Attempts per DART episode before a noise scale is given up as unusable: at which the noisy
expert succeeds less than 1 time in 5, the kept episodes are the lucky few, not the expert
correcting its perturbed states."""


RESULT_SETTINGS = ("demo_episodes", "demo_seed", "episodes", "eval_seed", "epochs", "batch_size",
                   "validation_episodes", "validation_seed", "dagger_demos", "dagger_rounds",
                   "dagger_episodes_per_round", "beta", "beta_decay", "previous_actions")
"""The settings the results depend on: recorded in ``settings.json`` by a study's first run and
required of every later one (tasks, models, methods, seeds and noise scales may change)."""


class UnusableNoiseError(NdpError):
    """A DART noise scale at which the expert succeeds too rarely to collect the dataset."""


@dataclass(frozen=True)
class CompoundingSettings:
    """The study's options (see the module docstring)."""

    out: Path
    tasks: tuple[str, ...] = ("throw", "pick", "push", "soccer", "faucet")
    methods: tuple[str, ...] = METHODS
    models: tuple[str, ...] = ("mlp", "ndp")
    seeds: tuple[int, ...] = (0, 1, 2)
    demos: Path = Path("datasets/demos")
    demo_episodes: int = 100
    demo_seed: int = 0
    episodes: int = 100
    eval_seed: int = 1_000_000
    validation_episodes: int = 50
    validation_seed: int = VALIDATION_SEED
    epochs: int = 71
    batch_size: int = 100
    noise_scales: tuple[float, ...] = (0.05, 0.1, 0.2)
    dagger_demos: int = 20
    dagger_rounds: int = 4
    dagger_episodes_per_round: int = 20
    beta: float = 0.5
    beta_decay: float = 0.5
    curve_tasks: tuple[str, ...] = ("throw", "push")
    jobs: int = 2
    previous_actions: str = "executed"
    dart_datasets: Path | None = None

    def __post_init__(self) -> None:
        problems = []
        if not self.noise_scales or any(not s > 0 for s in self.noise_scales):
            problems.append("--noise-scales must be one or more numbers > 0")
        for name in ("demo_episodes", "episodes", "validation_episodes", "epochs",
                     "batch_size", "dagger_demos", "dagger_episodes_per_round", "jobs"):
            if getattr(self, name) < 1:
                problems.append(f"--{name.replace('_', '-')} must be >= 1")
        if self.dagger_rounds < 0:
            problems.append("--dagger-rounds must be >= 0")
        if self.previous_actions not in PREVIOUS_ACTIONS:
            problems.append("--previous-actions must be executed or labels")
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            problems.append(f"--methods must be some of {', '.join(METHODS)}")
        if problems:
            raise NdpError("; ".join(problems))

    def table1(self, out: Path, demos: Path, **changes: Any) -> StudySettings:
        """Table 1's settings for one part of the study."""
        values = {"out": out, "demos": demos, "demo_episodes": self.demo_episodes,
                  "demo_seed": self.demo_seed, "episodes": self.episodes,
                  "eval_seed": self.eval_seed, "epochs": self.epochs,
                  "batch_size": self.batch_size, "jobs": 1, "videos": 0,
                  "stop_at_success": True, "previous_actions": self.previous_actions}
        values.update(changes)
        return StudySettings(**values)


def _noise_name(scale: float) -> str:
    return f"noise{scale:g}"


def choose_scale(scores: dict[float, float]) -> float:
    """DART's rule: the scale with the highest validation success (ties: the smaller)."""
    return min(scores, key=lambda scale: (-scores[scale], scale))


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


class CompoundingStudy:
    """The steps of the study, each run at most once per output (thread-safe)."""

    def __init__(self, settings: CompoundingSettings) -> None:
        self.s = settings
        self.out = Path(settings.out)
        self.bc = Grid(settings.table1(self.out / "bc", Path(settings.demos)))
        self._locks: dict[str, threading.Lock] = {}
        self._guard = threading.Lock()

    def _lock(self, key: str) -> threading.Lock:
        with self._guard:
            return self._locks.setdefault(key, threading.Lock())

    # --- DART -----------------------------------------------------------------------------

    def dart_grid(self, scale: float) -> Grid:
        """Table 1's grid on the DART datasets of noise ``scale``."""
        name = _noise_name(scale)
        datasets = self.s.dart_datasets or self.out / "dart" / "datasets"
        return Grid(self.s.table1(self.out / "dart" / name, Path(datasets) / name))

    def dart_dataset(self, task: str, scale: float) -> Path:
        """The DART dataset of ``task`` at noise ``scale``, collected when missing.

        Raises:
            UnusableNoiseError: the noisy expert succeeds too rarely for ``--only-success``
                (recorded in ``unusable.json``, so the scale is not tried again).
        """
        grid = self.dart_grid(scale)
        path = Path(grid.s.demos) / task
        unusable = Path(grid.s.out) / task / UNUSABLE
        with self._lock(f"dart-collect:{task}:{scale}"):
            if unusable.is_file():
                raise UnusableNoiseError(json.loads(unusable.read_text())["reason"])
            if _episodes(path) < self.s.demo_episodes:  # missing, or left short: interrupted,
                # or given up by another study whose datasets these are (``dart_datasets``)
                command = [*collect_command(grid.s, task), "--action-noise", f"{scale:g}",
                           "--max-attempts", str(DART_ATTEMPTS * self.s.demo_episodes)]
                if (path / "meta" / "info.json").is_file():
                    command.append("--resume")
                try:
                    run_cli(command, Path(grid.s.out) / task / "collect.log")
                except NdpError as err:
                    if "success rate too low" not in str(err):
                        raise
                    reason = (f"noise {scale:g} on {task}: the noisy expert succeeds too "
                              f"rarely to collect {self.s.demo_episodes} successful episodes")
                    write_text(unusable, json.dumps({"reason": reason, "collect": str(err)},
                                                    indent=2) + "\n")
                    raise UnusableNoiseError(reason) from None
        return path

    def dart_validation(self, task: str, model: str, scale: float) -> dict:
        """The seed-0 run of ``model`` on the DART data of ``scale``, on validation episodes.

        ``success_rate`` is None where the scale is unusable (see :meth:`dart_dataset`).
        """
        grid = self.dart_grid(scale)
        run = Run(task, model, self.s.seeds[0], f"{model}-seed{self.s.seeds[0]}")
        report = Path(grid.s.out) / task / f"{run.name}.validation.json"
        with self._lock(f"dart-validation:{task}:{model}:{scale}"):
            if not report.is_file():
                try:
                    self.dart_dataset(task, scale)
                except UnusableNoiseError as err:
                    return {"success_rate": None, "unusable": str(err)}
                folder = grid.train(run)
                run_cli(["eval", "--checkpoint", str(folder), "--episodes",
                      str(self.s.validation_episodes), "--seed", str(self.s.validation_seed),
                      "--workers", "1", "--stop-at-success", "--out", str(report)],
                     folder.with_suffix(".log"))
        return json.loads(report.read_text())

    def dart_choice(self, task: str, model: str) -> float:
        """The noise scale with the highest validation success (ties: the smaller)."""
        scores = {scale: self.dart_validation(task, model, scale)["success_rate"]
                  for scale in self.s.noise_scales}
        scores = {scale: rate for scale, rate in scores.items() if rate is not None}
        if not scores:
            raise NdpError(f"no DART noise scale of {list(self.s.noise_scales)} is usable on "
                           f"{task}: the noisy expert succeeds too rarely at each")
        return choose_scale(scores)

    def dart_run(self, task: str, model: str, seed: int) -> dict:
        """A DART run at the chosen noise scale, on the evaluation episodes."""
        scale = self.dart_choice(task, model)
        self.dart_dataset(task, scale)
        return self.dart_grid(scale).evaluate(Run(task, model, seed, f"{model}-seed{seed}"))

    # --- DAgger ---------------------------------------------------------------------------

    def dagger_folder(self, task: str, model: str, seed: int) -> Path:
        """The ``ndp-il dagger`` folder of one run."""
        return self.out / "dagger" / task / f"{model}-seed{seed}"

    def dagger_report(self, task: str, model: str, seed: int, round_index: int) -> Path:
        """Where round ``round_index`` of a DAgger run is scored on the evaluation episodes."""
        folder = self.dagger_folder(task, model, seed)
        return folder.parent / f"{folder.name}.round{round_index}.eval.json"

    def dagger_train(self, task: str, model: str, seed: int) -> dict:
        """``ndp-il dagger`` (continued when it stopped); its ``dagger.json``."""
        folder = self.dagger_folder(task, model, seed)
        with self._lock(f"dagger:{task}:{model}:{seed}"):
            record = _read(folder / "dagger.json")
            finished = record is not None and len(record.get("rounds", [])) \
                == self.s.dagger_rounds + 1
            if not finished:
                command = ["dagger", "--model", model, "--task", task, "--demos",
                           str(self.s.dagger_demos), "--rounds", str(self.s.dagger_rounds),
                           "--episodes-per-round", str(self.s.dagger_episodes_per_round),
                           "--beta", f"{self.s.beta:g}", "--beta-decay",
                           f"{self.s.beta_decay:g}", "--epochs", str(self.s.epochs),
                           "--batch-size", str(self.s.batch_size), "--validation-episodes",
                           "20", "--seed", str(seed), "--out", str(folder)]
                if self.s.previous_actions != "executed":
                    command += ["--previous-actions", self.s.previous_actions]
                if record is not None or folder.exists():
                    command.append("--resume")
                run_cli(command, folder.with_suffix(".log"))
                record = _read(folder / "dagger.json")
        if record is None:
            raise NdpError(f"{folder}/dagger.json is missing after ndp-il dagger")
        return record

    def dagger_eval(self, task: str, model: str, seed: int, round_index: int) -> dict:
        """Round ``round_index`` of a DAgger run on the evaluation episodes."""
        record = self.dagger_train(task, model, seed)
        folder = self.dagger_folder(task, model, seed)
        report = self.dagger_report(task, model, seed, round_index)
        with self._lock(f"dagger-eval:{report}"):
            if not report.is_file():
                checkpoint = folder / record["rounds"][round_index]["checkpoint"]
                run_cli(["eval", "--checkpoint", str(checkpoint), "--episodes",
                      str(self.s.episodes), "--seed", str(self.s.eval_seed), "--workers", "1",
                      "--stop-at-success", "--out", str(report)], folder.with_suffix(".log"))
        return json.loads(report.read_text())

    # --- the grid -------------------------------------------------------------------------

    def steps(self) -> list[tuple[str, tuple]]:
        """Every step of ``methods``, task by task in the order given.

        Within a task the DART sweep comes first (its choice gates the DART runs).
        """
        steps: list[tuple[str, tuple]] = []
        runs = [(m, seed) for seed in self.s.seeds for m in self.s.models]
        for task in self.s.tasks:
            if "dart" in self.s.methods:
                steps += [("dart-validation", (task, m, scale)) for scale in self.s.noise_scales
                          for m in self.s.models]
            if "dagger" in self.s.methods:
                steps += [("dagger", (task, m, seed, self.s.dagger_rounds)) for m, seed in runs]
            if "dart" in self.s.methods:
                steps += [("dart", (task, m, seed)) for m, seed in runs]
            if "bc" in self.s.methods:
                steps += [("bc", (task, m, seed)) for m, seed in runs]
            steps.append(("expert", (task,)))
            if "dagger" in self.s.methods and task in self.s.curve_tasks:
                steps += [("dagger", (task, m, seed, k)) for k in range(self.s.dagger_rounds)
                          for m, seed in runs]
        return steps

    def _step(self, kind: str, item: tuple) -> Any:
        if kind == "dart-validation":
            return self.dart_validation(*item)
        if kind == "dagger":
            return self.dagger_eval(*item)
        if kind == "dart":
            return self.dart_run(*item)
        if kind == "bc":
            task, model, seed = item
            return self.bc.evaluate(Run(task, model, seed, f"{model}-seed{seed}"))
        return self.bc.expert(item[0])

    def check_settings(self, record: bool) -> None:
        """Refuse settings the study's results do not hold; record them on a new study.

        Raises:
            NdpError: one line naming the first contradicting option.
        """
        path = self.out / "settings.json"
        given = json.loads(json.dumps(asdict(self.s), default=str))
        recorded = _read(path)
        if recorded is not None:
            for key in RESULT_SETTINGS:
                # a setting added after the study was recorded had its default there
                if recorded.get(key, getattr(CompoundingSettings, key)) != given[key]:
                    raise NdpError(f"--{key.replace('_', '-')} {given[key]} contradicts the "
                                   f"study {self.out} (its results are for {recorded.get(key)},"
                                   f" see settings.json): repeat its settings or use another "
                                   f"--out")
        elif record:
            write_text(path, json.dumps(given, indent=2) + "\n")

    def run(self, progress: bool = True) -> None:
        """Every step, ``jobs`` at a time; a failed step is reported and the others go on.

        Raises:
            NdpError: naming how many steps failed (their logs say why).
        """
        self.out.mkdir(parents=True, exist_ok=True)
        self.check_settings(record=True)
        steps = self.steps()
        bar = None
        if progress:
            from ndp_il.core.progress import progress_bar

            bar = progress_bar(total=len(steps), desc=f"study {self.out.name}", unit="step")
        failures: list[str] = []
        began = time.perf_counter()
        with ThreadPoolExecutor(self.s.jobs) as pool:
            futures = {pool.submit(self._step, kind, item): (kind, item)
                       for kind, item in steps}
            for future in as_completed(futures):
                kind, item = futures[future]
                try:
                    future.result()
                except (NdpError, OSError, KeyError, IndexError) as err:
                    failures.append(f"{kind} {item}: {err}")
                    print(f"failed: {kind} {item}: {err}", file=sys.stderr, flush=True)
                if bar is not None:  # the postfix first: a log's line shows it with the count
                    bar.set_postfix(elapsed=f"{time.perf_counter() - began:.0f}s",
                                    refresh=False)
                    bar.update(1)
        if bar is not None:
            bar.close()
        if failures:
            raise NdpError(f"{len(failures)} of {len(steps)} study steps failed (first: "
                           f"{failures[0]})")


# --- the report -------------------------------------------------------------------------------


def _rate(path: Path) -> float | None:
    report = _read(path)
    return None if report is None else float(report["success_rate"])


def _episodes(dataset: Path) -> int:
    """The episodes a dataset holds (0 when it is missing)."""
    info = _read(dataset / "meta" / "info.json")
    return 0 if info is None else int(info["total_episodes"])


def _frames(dataset: Path) -> int | None:
    info = _read(dataset / "meta" / "info.json")
    return None if info is None else int(info["total_frames"])


def collect_results(settings: CompoundingSettings) -> dict:
    """Every finished run's figures, read from disk (nothing is run)."""
    s, out = settings, Path(settings.out)
    study = CompoundingStudy(settings)
    rows: list[dict] = []
    experts: dict[str, float] = {}
    chosen: dict[str, dict[str, float | None]] = {}
    validation: dict[str, dict[str, dict[str, float | None]]] = {}
    for task in s.tasks:
        rate = _rate(out / "bc" / task / "expert.eval.json")
        if rate is not None:
            experts[task] = rate
        for model in s.models:
            for seed in s.seeds:
                name = f"{model}-seed{seed}"
                rows.append({"task": task, "model": model, "seed": seed, "method": "bc",
                             "success_rate": _rate(out / "bc" / task / f"{name}.eval.json"),
                             "labelled_steps": _frames(Path(s.demos) / task)})
            scores, unusable = {}, []
            for scale in s.noise_scales:
                grid_out = out / "dart" / _noise_name(scale) / task
                if (grid_out / UNUSABLE).is_file():
                    unusable.append(scale)
                    continue
                scores[scale] = _rate(grid_out / f"{model}-seed{s.seeds[0]}.validation.json")
            validation.setdefault(task, {})[model] = {
                f"{k:g}": scores.get(k, "unusable" if k in unusable else None)
                for k in s.noise_scales}
            scale = None
            if scores and all(v is not None for v in scores.values()):
                scale = choose_scale(scores)
            chosen.setdefault(task, {})[model] = scale
            for seed in s.seeds:
                name = f"{model}-seed{seed}"
                rate = frames = None
                if scale is not None:
                    grid_out = out / "dart" / _noise_name(scale)
                    rate = _rate(grid_out / task / f"{name}.eval.json")
                    frames = _frames(Path(study.dart_grid(scale).s.demos) / task)
                rows.append({"task": task, "model": model, "seed": seed, "method": "dart",
                             "noise_scale": scale, "success_rate": rate,
                             "labelled_steps": frames})
            for seed in s.seeds:
                folder = study.dagger_folder(task, model, seed)
                record = _read(folder / "dagger.json") or {"rounds": []}
                steps = {r["round"]: r["expert_labelled_steps"] for r in record["rounds"]}
                curve = []
                for k in range(s.dagger_rounds + 1):
                    rate = _rate(study.dagger_report(task, model, seed, k))
                    curve.append({"round": k, "labelled_steps": steps.get(k),
                                  "success_rate": rate})
                last = curve[-1]
                rows.append({"task": task, "model": model, "seed": seed, "method": "dagger",
                             "success_rate": last["success_rate"],
                             "labelled_steps": last["labelled_steps"], "rounds": curve})
    return {"settings": json.loads(json.dumps(asdict(s), default=str)), "experts": experts,
            "dart_validation": validation, "dart_chosen": chosen, "rows": rows,
            "summary": summarise(rows)}


def summarise(rows: list[dict]) -> dict:
    """Per task, method and model: mean and population std of the finished seeds, and n."""
    import numpy as np

    table: dict = {}
    for row in rows:
        cell = table.setdefault(row["task"], {}).setdefault(row["method"], {}).setdefault(
            row["model"], {"rates": []})
        if row["success_rate"] is not None:
            cell["rates"].append(row["success_rate"])
    for methods in table.values():
        for models in methods.values():
            for cell in models.values():
                rates = np.asarray(cell["rates"], float)
                cell.update(n=int(rates.size),
                            mean=float(rates.mean()) if rates.size else None,
                            std=float(rates.std()) if rates.size else None)
    return table


def _cell(cell: dict, seeds: int) -> str:
    if not cell or cell["n"] == 0:
        return "-"
    text = f"{cell['mean']:.2f} +- {cell['std']:.2f}"
    return text if cell["n"] == seeds else f"{text} (n={cell['n']})"


def compounding_markdown(results: dict) -> str:
    """The table of the study: success per task, method and model, mean +- std over seeds."""
    s = results["settings"]
    models, seeds = s["models"], len(s["seeds"])
    header = ["task", "expert"] + [f"{METHOD_LABELS[m]} {MODEL_LABELS.get(x, x)}"
                                   for m in METHODS for x in models]
    lines = ["| " + " | ".join(header) + " |", "|---" + "|---:" * (len(header) - 1) + "|"]
    for task in s["tasks"]:
        expert = results["experts"].get(task)
        cells = [task, "-" if expert is None else f"{expert:.2f}"]
        for method in METHODS:
            for model in models:
                cells.append(_cell(results["summary"].get(task, {}).get(method, {})
                                   .get(model, {}), seeds))
        lines.append("| " + " | ".join(cells) + " |")
    chosen = ", ".join(f"{task} {model} {scale:g}" for task, per in results["dart_chosen"].items()
                       for model, scale in per.items() if scale is not None)
    lines += ["", f"Success on {s['episodes']} evaluation episodes from seed {s['eval_seed']}; "
              f"mean +- std over training seeds {', '.join(map(str, s['seeds']))} (n: the seeds "
              f"finished so far). DART's noise scale chosen on {s['validation_episodes']} "
              f"validation episodes from seed {s['validation_seed']} among "
              f"{', '.join(map(str, s['noise_scales']))}: {chosen or 'not yet'}. DAgger: "
              f"{s['dagger_demos']} demonstrations + {s['dagger_rounds']} rounds x "
              f"{s['dagger_episodes_per_round']} episodes, beta {s['beta']} x "
              f"{s['beta_decay']}^(k-1)."]
    return "\n".join(lines) + "\n"


def plot_curve(results: dict, task: str, path: Path) -> bool:
    """Success against expert-labelled steps on ``task``, written to ``path``.

    DAgger's rounds (mean +- std over seeds), BC and DART at their dataset sizes, the expert;
    False when nothing is finished yet.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [r for r in results["rows"] if r["task"] == task]
    colours = {"mlp": "tab:blue", "ndp": "tab:red"}
    fig, ax = plt.subplots(figsize=(8.4, 4.2))
    fig.subplots_adjust(left=0.08, right=0.74)  # the legend beside the axes, off the data
    drawn = False
    for model in results["settings"]["models"]:
        colour = colours.get(model, "tab:gray")
        runs = [r for r in rows if r["model"] == model and r["method"] == "dagger"]
        points = {}
        for run in runs:
            for point in run["rounds"]:
                if point["success_rate"] is not None and point["labelled_steps"] is not None:
                    points.setdefault(point["round"], []).append(
                        (point["labelled_steps"], point["success_rate"]))
        if points:
            xs = [np.mean([p[0] for p in points[k]]) for k in sorted(points)]
            ys = [np.mean([p[1] for p in points[k]]) for k in sorted(points)]
            es = [np.std([p[1] for p in points[k]]) for k in sorted(points)]
            ax.errorbar(xs, ys, yerr=es, color=colour, marker="o", capsize=3,
                        label=f"DAgger {MODEL_LABELS.get(model, model)}")
            drawn = True
        for method, marker, shift in (("bc", "s", -0.03), ("dart", "^", 0.03)):
            done = [r for r in rows if r["model"] == model and r["method"] == method
                    and r["success_rate"] is not None and r["labelled_steps"] is not None]
            if done:  # beside DAgger's last round (the same steps), not on top of it
                rates = [r["success_rate"] for r in done]
                x = np.mean([r["labelled_steps"] for r in done]) * (1 + shift)
                ax.errorbar([x], [np.mean(rates)],
                            yerr=[np.std(rates)], color=colour, marker=marker, capsize=3,
                            linestyle="none",
                            label=f"{METHOD_LABELS[method]} {MODEL_LABELS.get(model, model)}")
                drawn = True
    expert = results["experts"].get(task)
    if expert is not None:
        ax.axhline(expert, color="black", linestyle="--", linewidth=1, label="expert")
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xlabel("expert-labelled steps")
    ax.set_ylabel("success rate (evaluation episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{task}: success against expert-labelled steps (mean +- std over seeds)",
                 fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(alpha=0.3)
    save_png(fig, path)
    plt.close(fig)
    return True


def write_report(settings: CompoundingSettings) -> dict:
    """``compounding.md``, ``results.json`` and the curves from what is on disk."""
    results = {**collect_results(settings), "provenance": provenance()}
    out = Path(settings.out)
    write_text(out / "results.json", json.dumps(results, indent=2) + "\n")
    write_text(out / "compounding.md", compounding_markdown(results))
    results["plots"] = [str(out / f"compounding_{task}.png") for task in settings.curve_tasks
                        if task in settings.tasks
                        and plot_curve(results, task, out / f"compounding_{task}.png")]
    return results


__all__ = ["CompoundingSettings", "CompoundingStudy", "collect_results", "compounding_markdown",
           "plot_curve", "write_report"]


def parse_args(argv: list[str] | None = None) -> tuple[CompoundingSettings, Any]:
    """The command line's settings (``--help``); bad values are one-line errors."""
    import argparse

    from ndp_il.envs.registry import task_names

    d = CompoundingSettings(out=Path("runs/compounding"))
    p = argparse.ArgumentParser(
        prog="run_compounding",
        description="BC vs DART vs DAgger on the robot tasks (resumable; run again to "
                    "continue, --no-run to rewrite the report from what is finished)")
    p.add_argument("--out", type=Path, default=d.out)
    p.add_argument("--tasks", nargs="+", default=list(d.tasks), help=" | ".join(task_names()))
    p.add_argument("--models", nargs="+", default=list(d.models))
    p.add_argument("--methods", nargs="+", default=list(d.methods),
                   help="some of bc, dart, dagger (default: all three)")
    p.add_argument("--train-seeds", nargs="+", type=int, default=list(d.seeds))
    p.add_argument("--demos", type=Path, default=d.demos,
                   help="folder of Table 1's <task> demonstrations (collected when missing)")
    p.add_argument("--demo-episodes", type=int, default=d.demo_episodes)
    p.add_argument("--seed", type=int, default=d.demo_seed,
                   help="seed of the first demonstration (BC and DART)")
    p.add_argument("--episodes", type=int, default=d.episodes, help="evaluation episodes")
    p.add_argument("--eval-seed", type=int, default=d.eval_seed)
    p.add_argument("--validation-episodes", type=int, default=d.validation_episodes)
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--noise-scales", nargs="+", type=float, default=list(d.noise_scales),
                   help="DART's candidate noise scales (chosen on validation episodes)")
    p.add_argument("--dagger-demos", type=int, default=d.dagger_demos)
    p.add_argument("--dagger-rounds", type=int, default=d.dagger_rounds)
    p.add_argument("--dagger-episodes-per-round", type=int, default=d.dagger_episodes_per_round)
    p.add_argument("--beta", type=float, default=d.beta)
    p.add_argument("--beta-decay", type=float, default=d.beta_decay)
    p.add_argument("--curve-tasks", nargs="*", default=list(d.curve_tasks))
    p.add_argument("--jobs", type=int, default=d.jobs)
    p.add_argument("--previous-actions", choices=PREVIOUS_ACTIONS,
                   default=d.previous_actions,
                   help="the previous actions DART and DAgger runs train on (ndp-il train "
                        "--previous-actions; BC's data has no executed actions)")
    p.add_argument("--dart-datasets", type=Path, default=None,
                   help="folder of DART datasets (noise<S>/<task>) to use and extend "
                        "(default: --out/dart/datasets), e.g. another study's")
    p.add_argument("--no-run", action="store_true", help="only write the report")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    unknown = [t for t in [*args.tasks, *args.curve_tasks] if t not in task_names()]
    if unknown:
        raise NdpError(f"unknown task {unknown[0]!r} (known: {', '.join(task_names())})")
    from ndp_il.models.registry import check_model_name

    for model in args.models:
        check_model_name(model)
    settings = CompoundingSettings(
        out=args.out, tasks=tuple(args.tasks), models=tuple(args.models),
        methods=tuple(args.methods),
        seeds=tuple(args.train_seeds), demos=args.demos, demo_episodes=args.demo_episodes,
        demo_seed=args.seed, episodes=args.episodes, eval_seed=args.eval_seed,
        validation_episodes=args.validation_episodes, epochs=args.epochs,
        batch_size=args.batch_size, noise_scales=tuple(args.noise_scales),
        dagger_demos=args.dagger_demos, dagger_rounds=args.dagger_rounds,
        dagger_episodes_per_round=args.dagger_episodes_per_round, beta=args.beta,
        beta_decay=args.beta_decay, curve_tasks=tuple(args.curve_tasks), jobs=args.jobs,
        previous_actions=args.previous_actions, dart_datasets=args.dart_datasets)
    return settings, args


def main(argv: list[str] | None = None) -> int:
    """Run (or continue) the study, then write its report; one-line errors, exit 2."""
    try:
        settings, args = parse_args(argv)
        CompoundingStudy(settings).check_settings(record=False)
        failed = None
        if not args.no_run:
            try:
                CompoundingStudy(settings).run(progress=not args.no_progress)
            except NdpError as err:
                failed = err
        results = write_report(settings)
    except NdpError as err:
        print(f"run_compounding: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("run_compounding: interrupted; run the same command again to continue",
              file=sys.stderr)
        return 130
    out = Path(settings.out)
    print(compounding_markdown(results))
    print(f"wrote {out / 'compounding.md'}, {out / 'results.json'}"
          + "".join(f", {p}" for p in results["plots"]), flush=True)
    if failed is not None:
        print(f"run_compounding: {failed}", file=sys.stderr)
        return 1
    return 0
