"""Every ``ndp-il`` command a study builds parses with the real ``ndp-il`` parser, to the values
the study meant.

The studies run their steps as ``ndp-il`` argument lists (``ndp_il/studies``: Table 1's grid and
its ``--plan`` stage files, the compounding-error study, the LeRobot comparison's collection,
the digit studies); a typo in an option, or a value the option refuses, would only show when
that step runs, hours into a study. Here each builder is called for representative settings
(every task of the registry, every model, the resume and plan variants) and each command goes
through :func:`ndp_il.cli.build_parser`; nothing is executed: where a study builds its command
inline, its ``ndp-il`` runner is replaced by :class:`FakeNdpIl`, which parses the command and
leaves the files the real command would leave for the study's next step to read.
"""

from __future__ import annotations

import contextlib
import io
import json
import shlex
import subprocess
import sys
import threading
import types
from pathlib import Path

import pytest

from ndp_il.cli import build_parser, main
from ndp_il.envs.registry import task_names
from ndp_il.models.registry import DECLARED
from ndp_il.studies import (
    compounding,
    digit_data_efficiency,
    digit_tuning,
    lerobot_policies,
    table1,
    table2,
)
from ndp_il.studies.table1 import (
    Grid,
    Run,
    StudySettings,
    collect_command,
    eval_command,
    expert_command,
    plan_runs,
    train_command,
)

ROBOT_MODELS = DECLARED["robot"]
DIGIT_MODELS = DECLARED["digits"]
PROGRAM = [sys.executable, "-m", "ndp_il.cli"]  # how the digit studies start ndp-il


@pytest.fixture(scope="module")
def parser():
    return build_parser()


def parse(parser, command):
    """``ndp-il COMMAND`` parsed (its namespace), or the test fails with the parser's message."""
    assert all(isinstance(word, str) for word in command), command  # as a shell line shows it
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return parser.parse_args(list(command))
    except SystemExit:
        pytest.fail(f"ndp-il {shlex.join(command)} does not parse: {err.getvalue().strip()}")


def shell_commands(line: str) -> list[list[str]]:
    """The ``ndp-il`` commands of one shell line (each up to its redirection or operator)."""
    lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
    lexer.whitespace_split = True
    commands, current = [], None
    for token in lexer:
        if token == "ndp-il":
            current = []
            commands.append(current)
        elif current is not None and token in {">>", ">", "&&", "||", ")", ";", "|"}:
            current = None
        elif current is not None:
            current.append(token)
    return commands


# --- Table 1: the builders ----------------------------------------------------------------
def _settings(tmp_path: Path, variant: str) -> StudySettings:
    if variant == "defaults":
        return StudySettings(out=tmp_path / "grid")
    return StudySettings(out=tmp_path / "my grid", demos=tmp_path / "my demos", demo_episodes=7,
                         demo_seed=5, episodes=9, eval_seed=2_000_123, epochs=3, batch_size=17,
                         videos=1, noise_scale=2.0, stop_at_success=True,
                         previous_actions="labels")


def check_collect(a, s: StudySettings, task: str, out: Path | None = None) -> None:
    assert (a.command, a.task, a.episodes, a.seed) == ("collect", task, s.demo_episodes,
                                                      s.demo_seed)
    assert a.only_success and a.out == str(out or Path(s.demos) / task)


def check_expert(a, s: StudySettings, task: str) -> None:
    assert (a.command, a.expert_action, a.task) == ("expert", "eval", task)
    assert (a.episodes, a.seed, a.noise_scale) == (s.episodes, s.eval_seed, s.noise_scale)
    assert a.out == str(Path(s.out) / task / f"expert{s.suffix}")


def check_train(a, s: StudySettings, run: Run, resume: bool) -> None:
    assert (a.command, a.model, a.seed, a.epochs) == ("train", run.model, run.seed, s.epochs)
    assert a.dataset == str(Path(s.demos) / run.task)
    assert a.out == str(Path(s.out) / run.task / run.name)
    assert (a.resume, a.overwrite) == (resume, not resume)
    if resume:  # a resumed run keeps its recorded options
        assert a.batch_size is a.model_config is a.previous_actions is None
        return
    assert a.batch_size == s.batch_size
    assert json.loads(a.model_config or "{}") == run.model_config
    assert a.previous_actions == (None if s.previous_actions == "executed"
                                  else s.previous_actions)


def check_eval(a, s: StudySettings, run: Run) -> None:
    folder = Path(s.out) / run.task / run.name
    assert (a.command, a.checkpoint, a.workers) == ("eval", str(folder), 1)
    assert (a.episodes, a.seed, a.noise_scale) == (s.episodes, s.eval_seed, s.noise_scale)
    assert a.out == str(folder.parent / f"{run.name}{s.suffix}") and a.video is None
    assert a.stop_at_success == s.stop_at_success


@pytest.mark.parametrize("variant", ["defaults", "robustness"])
def test_table1_builds_commands_that_parse_for_every_task_and_model(parser, tmp_path, variant):
    s = _settings(tmp_path, variant)
    runs = [*plan_runs(task_names(), ROBOT_MODELS, [0, 4]),
            *plan_runs(task_names(), ["ndp"], [1], {t: [1, 25] for t in task_names()})]
    assert {r.task for r in runs} == set(task_names())
    for task in task_names():
        check_collect(parse(parser, collect_command(s, task)), s, task)
        check_expert(parse(parser, expert_command(s, task)), s, task)
    for run in runs:
        for resume in (False, True):
            check_train(parse(parser, train_command(s, run, resume=resume)), s, run, resume)
        check_eval(parse(parser, eval_command(s, run)), s, run)


class FakeNdpIl:
    """In place of a study's ``ndp-il`` step: parses the command, records it and writes what
    the real command leaves for the study to read (a dataset's metadata, a checkpoint's
    ``config.json``, a report, a DAgger record), without running anything."""

    def __init__(self, parser) -> None:
        self.parser = parser
        self.commands: list[tuple[list[str], object]] = []
        self._lock = threading.Lock()

    def __call__(self, args: list[str], log: Path | None = None) -> int:
        a = parse(self.parser, args)
        with self._lock:
            self.commands.append((list(args), a))
        if a.command == "collect":
            meta = Path(a.out) / "meta"
            meta.mkdir(parents=True, exist_ok=True)
            (meta / "info.json").write_text(json.dumps({"total_episodes": a.episodes,
                                                        "total_frames": 50 * a.episodes}))
            (meta / "ndp_il.json").write_text(json.dumps({
                "task": a.task, "seed": a.seed, "only_success": a.only_success,
                "camera": "side" if a.video else None}))
        elif a.command == "train":
            Path(a.out).mkdir(parents=True, exist_ok=True)
            (Path(a.out) / "config.json").write_text(json.dumps({"epoch": a.epochs}))
            (Path(a.out) / "metrics.jsonl").write_text(json.dumps(
                {"epoch": a.epochs, "valid_px2": 1.0, "test_px2": 2.0}) + "\n")
        elif a.command in ("eval", "expert"):
            if getattr(a, "video", None):
                Path(a.video).mkdir(parents=True, exist_ok=True)
            if a.out is not None:
                Path(a.out).parent.mkdir(parents=True, exist_ok=True)
                Path(a.out).write_text(json.dumps({
                    "success_rate": 0.5, "success_ci95": [0.2, 0.8], "mean_return": 1.0,
                    "episodes": a.episodes, "seed": a.seed, "noise_scale": a.noise_scale}))
        elif a.command == "dagger":
            Path(a.out).mkdir(parents=True, exist_ok=True)
            (Path(a.out) / "dagger.json").write_text(json.dumps({"rounds": [
                {"round": k, "checkpoint": f"round_{k:03d}"} for k in range(a.rounds + 1)]}))
        elif a.command == "compare":
            Path(a.out).mkdir(parents=True, exist_ok=True)
            (Path(a.out) / "table.md").write_text("| model | px^2 |\n\nnotes\n")
        return 0

    def of(self, command: str) -> list:
        return [a for _, a in self.commands if a.command == command]


@pytest.fixture
def fake_cli(parser, monkeypatch):
    """Table 1's and the compounding study's steps go to a :class:`FakeNdpIl`."""
    fake = FakeNdpIl(parser)
    monkeypatch.setattr(table1, "run_cli", fake)
    monkeypatch.setattr(compounding, "run_cli", fake)
    # the fake datasets have metadata only: what they hold is not this test's question
    monkeypatch.setattr(table1, "check_demos", lambda *args, **kwargs: None)
    return fake


def test_the_table1_grid_runs_its_steps_as_commands_that_parse(fake_cli, tmp_path):
    s = _settings(tmp_path, "robustness")
    s.noise_scale = 1.0  # the videos are recorded on the task's own start distribution
    runs = plan_runs(task_names(), ROBOT_MODELS, [0, 2])
    unfinished = runs[0]  # stopped at epoch 1 of 3: resumed
    folder = Path(s.out) / unfinished.task / unfinished.name
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"epoch": 1}))
    rows, experts = Grid(s).run(runs, progress=False)
    assert len(rows) == len(runs) and len(experts) == len(task_names())
    for task in task_names():
        collects = [a for a in fake_cli.of("collect") if a.task == task]
        assert len(collects) == 1  # once per task, however many runs need it
        check_collect(collects[0], s, task)
    trains = {a.out: a for a in fake_cli.of("train")}
    evals = [a for a in fake_cli.of("eval") if a.video is None]
    videos = [a for a in fake_cli.of("eval") if a.video is not None]
    for run in runs:
        check_train(trains[str(Path(s.out) / run.task / run.name)], s, run, run == unfinished)
        check_eval(next(a for a in evals if a.checkpoint.endswith(f"/{run.task}/{run.name}")),
                   s, run)
    assert len(trains) == len(evals) == len(runs)
    assert len(videos) == len(task_names()) * len(ROBOT_MODELS)  # a task and model's first run
    for a in videos:
        assert (a.episodes, a.video_episodes, a.seed) == (s.videos, s.videos, s.eval_seed)
        assert Path(a.video).parent.parent == Path(s.out) / "videos" and a.out is None


def test_the_report_plan_writes_shell_lines_whose_commands_parse(parser, tmp_path, capsys):
    grid, demos, plan = tmp_path / "my grid", tmp_path / "my demos", tmp_path / "the plan"
    argv = ["report", "--grid", str(grid), "--demos", str(demos), "--tasks", *task_names(),
            "--models", *ROBOT_MODELS, "--train-seeds", "0", "3", "--demo-episodes", "6",
            "--seed", "2", "--episodes", "4", "--eval-seed", "3000000", "--epochs", "5",
            "--batch-size", "11", "--jobs", "3", "--videos", "1", "--noise-scale", "2",
            "--stop-at-success"]
    assert main([*argv, "--plan", str(plan)]) == 0
    capsys.readouterr()
    s = StudySettings(out=grid, demos=demos, demo_episodes=6, demo_seed=2, episodes=4,
                      eval_seed=3_000_000, epochs=5, batch_size=11, jobs=3, videos=1,
                      noise_scale=2.0, stop_at_success=True)
    stages = [(plan / f"stage{i}.txt").read_text().splitlines() for i in (1, 2, 3)]
    runs = plan_runs(task_names(), ROBOT_MODELS, [0, 3])  # the slowest tasks first
    tasks = list(dict.fromkeys(r.task for r in runs))
    assert sorted(tasks) == sorted(task_names())
    for task, line in zip(tasks, stages[0], strict=True):
        collect, expert = shell_commands(line)
        check_collect(parse(parser, collect), s, task)
        check_expert(parse(parser, expert), s, task)
    for run, line in zip(runs, stages[1], strict=True):
        train, evaluate = shell_commands(line)
        check_train(parse(parser, train), s, run, resume=False)
        check_eval(parse(parser, evaluate), s, run)
    [report] = stages[2]
    [words] = shell_commands(report)
    again, first = vars(parse(parser, words)), vars(parse(parser, argv))
    assert again.pop("no_progress") and not first.pop("no_progress")
    assert first.pop("plan") is None and again.pop("plan") is None
    assert again == first  # stage 3 is the same report, with the same settings


# --- the compounding-error study (DART, DAgger, BC) -----------------------------------------
@pytest.mark.parametrize("previous_actions", ["executed", "labels"])
def test_the_compounding_study_runs_its_steps_as_commands_that_parse(fake_cli, tmp_path,
                                                                     previous_actions):
    s = compounding.CompoundingSettings(
        out=tmp_path / "study", tasks=task_names(), models=("mlp", "ndp"), seeds=(0, 2),
        demos=tmp_path / "demos", demo_episodes=6, demo_seed=3, episodes=5, eval_seed=1_500_000,
        validation_episodes=4, epochs=2, batch_size=9, noise_scales=(0.1, 0.3), dagger_demos=3,
        dagger_rounds=2, dagger_episodes_per_round=2, beta=0.6, beta_decay=0.4,
        curve_tasks=("throw",), jobs=1, previous_actions=previous_actions)
    # an interrupted DART collection and an interrupted DAgger run: both continued
    short = s.out / "dart" / "datasets" / "noise0.1" / "push" / "meta"
    short.mkdir(parents=True)
    (short / "info.json").write_text(json.dumps({"total_episodes": 2}))
    stopped = s.out / "dagger" / "pick" / "ndp-seed2"
    stopped.mkdir(parents=True)
    compounding.CompoundingStudy(s).run(progress=False)

    previous = None if previous_actions == "executed" else previous_actions
    collects = fake_cli.of("collect")
    dart = [a for a in collects if a.action_noise is not None]
    assert {(a.task, float(a.action_noise)) for a in dart} == {(t, n) for t in task_names()
                                                              for n in s.noise_scales}
    for a in collects:
        assert (a.episodes, a.seed, a.only_success) == (s.demo_episodes, s.demo_seed, True)
    for a in dart:
        assert a.max_attempts == compounding.DART_ATTEMPTS * s.demo_episodes
        assert a.out == str(s.out / "dart" / "datasets" / f"noise{a.action_noise}" / a.task)
        assert a.resume == (a.out == str(short.parent))
    assert sorted(a.out for a in collects if a.action_noise is None) == sorted(
        str(s.demos / t) for t in task_names())
    for a in fake_cli.of("train"):
        folder = Path(a.out)  # bc/<task>/<run> or dart/noise<S>/<task>/<run>
        task, group = folder.parent.name, folder.parent.parent
        assert a.dataset == str(s.demos / task if group == s.out / "bc"
                                else s.out / "dart" / "datasets" / group.name / task)
        assert a.model in s.models
        assert (a.seed, a.epochs, a.batch_size) == (int(folder.name[-1]), s.epochs,
                                                    s.batch_size)
        assert a.previous_actions == previous and not a.resume
    evals = fake_cli.of("eval")
    validation = [a for a in evals if a.out.endswith(".validation.json")]
    assert len(validation) == len(task_names()) * len(s.models) * len(s.noise_scales)
    for a in evals:
        assert a.stop_at_success and a.workers == 1
        assert (a.episodes, a.seed) == ((s.validation_episodes, s.validation_seed)
                                        if a in validation else (s.episodes, s.eval_seed))
    daggers = fake_cli.of("dagger")
    assert len(daggers) == len(task_names()) * len(s.models) * len(s.seeds)
    for a in daggers:
        assert (a.demos, a.rounds, a.episodes_per_round) == (3, 2, 2)
        assert (a.beta, a.beta_decay, a.epochs, a.batch_size) == (0.6, 0.4, 2, 9)
        assert a.out == str(s.out / "dagger" / a.task / f"{a.model}-seed{a.seed}")
        assert a.previous_actions == (previous or "executed")
        assert a.resume == (a.out == str(stopped))
    rounds = [a for a in evals if ".round" in a.out]
    assert {a.checkpoint.rsplit("round_", 1)[1] for a in rounds if "/throw/" in a.out} == {
        "000", "001", "002"}  # every round of a curve task is scored
    experts = fake_cli.of("expert")
    assert sorted(a.task for a in experts) == sorted(task_names())
    assert all((a.episodes, a.seed) == (s.episodes, s.eval_seed) for a in experts)


# --- the LeRobot comparison's collections ---------------------------------------------------
def test_the_lerobot_comparison_collects_with_commands_that_parse(parser, tmp_path, capsys):
    s = lerobot_policies.Settings(out=tmp_path / "out", demos=tmp_path / "state sets",
                                  camera_demos=tmp_path / "camera sets", demo_episodes=8,
                                  demo_seed=4)
    for name, setup in lerobot_policies.SETUPS.items():
        for resume in (False, True):
            a = parse(parser, lerobot_policies.dataset_command(s, name, resume=resume))
            assert (a.task, a.episodes, a.seed, a.only_success) == (setup.task, 8, 4, True)
            assert a.out == str(s.dataset(name)) and a.resume == resume
            assert bool(a.video) == (setup.camera is not None)
    assert lerobot_policies.main(["--dry-run", "--out", str(s.out), "--demos", str(s.demos),
                                  "--camera-demos", str(s.camera_demos),
                                  "--setups", ",".join(lerobot_policies.SETUPS)]) == 0
    shown = [shlex.split(line)[1:] for line in capsys.readouterr().out.splitlines()
             if line.startswith("ndp-il ")]
    assert len(shown) == len(lerobot_policies.SETUPS)
    for words in shown:
        assert parse(parser, words).command == "collect"


# --- the digit studies ----------------------------------------------------------------------
@pytest.fixture
def fake_run_ndp_il(parser, monkeypatch):
    """The digit studies' ``run_ndp_il`` replaced by a :class:`FakeNdpIl`."""
    fake = FakeNdpIl(parser)

    def run_ndp_il(arguments, in_process, log=None):
        return fake(arguments, log)

    monkeypatch.setattr(digit_tuning, "run_ndp_il", run_ndp_il)
    monkeypatch.setattr(digit_data_efficiency, "run_ndp_il", run_ndp_il)
    return fake


def test_the_digit_tuning_study_builds_commands_that_parse(fake_run_ndp_il, tmp_path, capsys):
    out, dataset = tmp_path / "tune out", str(tmp_path / "digits")
    resumed = out / "trials" / "ndp" / "trial1"  # stopped at epoch 1 of 2
    resumed.mkdir(parents=True)
    (resumed / "config.json").write_text(json.dumps({"epoch": 1}))
    assert digit_tuning.main(["--dataset", dataset, "--out", str(out), "--trials", "3",
                              "--seeds", "0", "5", "--epochs", "2", "--eval-every", "1",
                              "--validation-fraction", "0.2", "--trace-limit", "7",
                              "--in-process"]) == 0
    capsys.readouterr()
    trains = fake_run_ndp_il.of("train")
    assert len(trains) == len(DIGIT_MODELS) * (3 + 2)
    for model in DIGIT_MODELS:
        settings = digit_tuning.draw_settings(model, 3, 0)
        for i, setting in enumerate(settings):
            a = next(a for a in trains if a.out == str(out / "trials" / model / f"trial{i}"))
            assert (a.model, a.dataset, a.seed, a.epochs, a.eval_every) == (model, dataset, 0,
                                                                          2, 1)
            assert (a.lr, a.lr_schedule) == (setting["lr"], setting["lr_schedule"])
            assert json.loads(a.model_config or "{}") == setting["model_config"]
            assert a.validation_fraction == 0.2
            assert (a.resume, a.overwrite) == ((True, False) if a.out == str(resumed)
                                               else (False, True))
        finals = [a for a in trains if a.out.startswith(str(out / "final"))
                  and a.model == model]
        assert sorted(a.seed for a in finals) == [0, 5]
        assert all(a.validation_fraction is None for a in finals)
    compares = fake_run_ndp_il.of("compare")
    assert [a.robot_limits for a in compares] == [False, True]
    for a in compares:
        assert sorted(a.checkpoints) == sorted(
            str(out / "final" / f"{m}-seed{s}") for m in DIGIT_MODELS for s in (0, 5))
        assert (a.dataset, a.trace_limit, a.overwrite) == (dataset, 7, True)


def test_the_digit_data_efficiency_study_builds_commands_that_parse(fake_run_ndp_il, tmp_path,
                                                                    monkeypatch, capsys):
    out, dataset = tmp_path / "efficiency", str(tmp_path / "digits")
    monkeypatch.setattr(digit_data_efficiency, "training_digits", lambda path: 1000)
    tuning = tmp_path / "tuning.json"
    chosen = {m: {"lr": 3e-4, "lr_schedule": "cosine",
                  "model_config": {"n_basis": 20} if m == "ndp" else {}} for m in DIGIT_MODELS}
    tuning.write_text(json.dumps({"chosen": chosen}))
    resumed = out / "n100" / "cnn-seed1"
    resumed.mkdir(parents=True)
    (resumed / "config.json").write_text(json.dumps({"epoch": 1}))
    assert digit_data_efficiency.main(["--dataset", dataset, "--out", str(out), "--sizes", "100",
                                       "1000", "--seeds", "1", "--epochs", "3", "--tuning",
                                       str(tuning), "--in-process"]) == 0
    capsys.readouterr()
    trains = fake_run_ndp_il.of("train")
    assert len(trains) == len(DIGIT_MODELS) * 2
    for a in trains:
        size = int(Path(a.out).parent.name[1:])
        epochs = digit_data_efficiency.epochs_for(size, 1000, 3)
        assert (a.dataset, a.seed, a.train_limit, a.epochs) == (dataset, 1, size, epochs)
        assert a.eval_every == max(1, epochs // 5)
        assert (a.lr, a.lr_schedule) == (3e-4, "cosine")
        assert json.loads(a.model_config or "{}") == chosen[a.model]["model_config"]
        assert a.resume == (a.out == str(resumed)) != a.overwrite


def test_the_table2_study_builds_commands_that_parse(parser, tmp_path, monkeypatch, capsys):
    out, dataset = tmp_path / "table2", str(tmp_path / "digits")
    for name, epoch in (("cnn-seed0", 1), ("ndp-seed1", 3)):  # one to resume, one finished
        (out / name).mkdir(parents=True)
        (out / name / "config.json").write_text(json.dumps({"epoch": epoch}))
    seen = []

    def run(command, check=False, **kwargs):
        assert command[:3] == PROGRAM, command
        seen.append(parse(parser, command[3:]))
        if seen[-1].command == "compare":  # what the real compare leaves for the summary
            folder = Path(seen[-1].out)
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "reports.json").write_text(json.dumps({"reports": [
                {"model": Path(c).name.rsplit("-seed", 1)[0], "checkpoint": c,
                 "test": {"px2": 0.5}, "train": {"px2": 0.25}}
                for c in seen[-1].checkpoints]}))
        return subprocess.CompletedProcess(command, 0)

    monkeypatch.setattr(table2, "subprocess", types.SimpleNamespace(run=run,
                                                                   STDOUT=subprocess.STDOUT))
    assert table2.main(["--dataset", dataset, "--out", str(out), "--seeds", "0", "1",
                        "--epochs", "3", "--eval-every", "2", "--jobs", "1", "--device", "cpu",
                        "--trace-limit", "9"]) == 0
    capsys.readouterr()
    trains = [a for a in seen if a.command == "train"]
    assert sorted(Path(a.out).name for a in trains) == sorted(
        f"{m}-seed{s}" for m in DIGIT_MODELS for s in (0, 1) if (m, s) != ("ndp", 1))
    for a in trains:
        assert (a.dataset, a.epochs, a.eval_every, a.device) == (dataset, 3, 2, "cpu")
        assert a.model == Path(a.out).name.rsplit("-seed", 1)[0]
        assert a.seed == int(Path(a.out).name.rsplit("-seed", 1)[1])
        assert a.resume == (Path(a.out).name == "cnn-seed0") != a.overwrite
    [compare] = [a for a in seen if a.command == "compare"]
    results = json.loads((out / "results.json").read_text())  # Table 2's results file
    assert set(results["summary"]) == set(DIGIT_MODELS) and results["settings"]["seeds"] == [0, 1]
    assert results["provenance"]["commit"]
    assert sorted(compare.checkpoints) == sorted(
        str(out / f"{m}-seed{s}") for m in DIGIT_MODELS for s in (0, 1))
    assert (compare.dataset, compare.trace_limit, compare.overwrite) == (dataset, 9, True)
    assert compare.out == str(out / "compare")
