"""``ndp-il report``: the robot imitation study (the paper's Table 1), run and reported.

Collects the demonstrations that are missing, trains and evaluates every task x model x
training seed that has no report yet, evaluates the expert on the same seeds, records a few
MP4s, and writes ``table1.md``, ``table1.png`` and ``results.json`` into ``--grid``
(:mod:`ndp_il.studies.table1`). Resumable: run it again after a stop and it continues; ``--no-run``
only rewrites the report from what is finished. Registered in :mod:`ndp_il.cli` as
``COMMANDS["report"]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ndp_il.cli.args import add_seed, announce, float_in, int_in
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import TASKS, task_names
from ndp_il.models.registry import DECLARED

ROBOT_MODELS = DECLARED["robot"]  # the model registry's robot names, read without torch


def add_report(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il report``."""
    p = subparsers.add_parser(
        "report", help="run (or resume) the robot Table 1 grid and write its report",
        description="For each task: collect demonstrations with the shipped expert (when "
                    "missing), train every model with every training seed, evaluate each "
                    "checkpoint and the expert on the same seeded episodes, record MP4s; "
                    "write table1.md, table1.png and results.json. Finished steps are never "
                    "redone.")
    p.add_argument("--grid", required=True,
                   help="folder of the study: created, or continued where it stopped (a "
                        "working folder, so not an --out that must not exist)")
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=task_names(),
                   help="tasks (default: the paper's five)")
    p.add_argument("--models", nargs="+", default=["mlp", "ndp", "cnn-dmp"],
                   choices=ROBOT_MODELS)
    p.add_argument("--train-seeds", type=int_in(0, 2**31 - 1), nargs="+", default=[0, 1, 2])
    p.add_argument("--demos", default="datasets/demos",
                   help="folder of <task> datasets (collected there when missing)")
    p.add_argument("--demo-episodes", type=int_in(1, 100_000), default=100,
                   help="demonstrations collected per task (default 100)")
    add_seed(p, help_text="seed of the first collected demonstration (default 0)")
    p.add_argument("--episodes", type=int_in(1, 100_000), default=100,
                   help="evaluation episodes per checkpoint (default 100)")
    p.add_argument("--eval-seed", type=int_in(0, 2**31 - 1), default=1_000_000,
                   help="seed of the first evaluation episode (default 1000000)")
    p.add_argument("--epochs", type=int_in(1, 100_000), default=71)
    p.add_argument("--batch-size", type=int_in(1, 1_000_000), default=100)
    p.add_argument("--jobs", type=int_in(1, 256), default=2,
                   help="steps (processes) at a time (default 2)")
    p.add_argument("--videos", type=int_in(0, 100), default=2,
                   help="MP4s per task and model (default 2; 0: none)")
    p.add_argument("--noise-scale", type=float_in(0.0, 100.0), default=1.0,
                   help="evaluate on a start distribution with this much position noise "
                        "(2: the robustness study; reports table1_noise2.*)")
    p.add_argument("--stop-at-success", action="store_true",
                   help="end Meta-World evaluation episodes at their first success (the same "
                        "success rates, several times faster; returns then stop there)")
    p.add_argument("--no-run", action="store_true",
                   help="only write the report from the finished runs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--plan", default=None, metavar="DIR",
                   help="run nothing: write the grid into DIR as independent shell lines in "
                        "three stages (stage1.txt, stage2.txt, stage3.txt), a line runner and "
                        "a SLURM job-array submitter (slurm.sh); a new folder")
    return p


def check_grid_folder(grid: str) -> None:
    """Check ``--grid`` as every output is checked (a grid is continued in place).

    It must be a writable folder, new or continued, never a dataset or checkpoint nor inside
    one.
    """
    from ndp_il.core.atomic import FOLDER, check_output, is_dataset_or_checkpoint

    if grid == "":
        raise NdpError("--grid is empty")
    path = Path(grid)
    check_output(path, kind=FOLDER, resume=path.exists(), option_name="grid")
    what = is_dataset_or_checkpoint(path)
    if what:
        raise NdpError(f"--grid {grid} is a dataset or checkpoint (a {what}); a grid is a "
                       f"folder of its own")


def run_report(args: argparse.Namespace) -> int:
    """Run ``ndp-il report``."""
    check_grid_folder(args.grid)  # before the study's imports (MuJoCo's take ~1 s)
    from ndp_il.core.atomic import lock_output
    from ndp_il.studies.table1 import (
        Grid,
        StudySettings,
        check_existing_demos,
        check_grid_settings,
        plan_runs,
        write_report,
    )

    settings = StudySettings(out=Path(args.grid), demos=Path(args.demos),
                             demo_episodes=args.demo_episodes, demo_seed=args.seed,
                             episodes=args.episodes, eval_seed=args.eval_seed,
                             epochs=args.epochs, batch_size=args.batch_size, jobs=args.jobs,
                             videos=args.videos, noise_scale=args.noise_scale,
                             stop_at_success=args.stop_at_success)
    if args.seed <= args.eval_seed < args.seed + 2 * args.demo_episodes or \
            args.eval_seed <= args.seed < args.eval_seed + args.episodes:
        raise NdpError(f"--eval-seed {args.eval_seed} is too close to the demonstration "
                       f"seeds from --seed {args.seed}: evaluation must use unseen starts")
    out = Path(args.grid)
    if args.plan is not None:
        return _write_plan(args, settings)
    if not args.no_run:  # what the demonstrations are, before the grid records anything
        check_existing_demos(settings, args.tasks)
    check_grid_settings(settings, record=not args.no_run)
    runs = plan_runs(args.tasks, args.models, args.train_seeds)
    if not args.no_run:
        announce(f"report: {len(runs)} runs in {out}, {args.jobs} at a time")
    with lock_output(out, "--grid"):
        if not args.no_run:
            out.mkdir(parents=True, exist_ok=True)
            Grid(settings).run(runs, progress=not args.no_progress)
        results = write_report(settings, runs, args.models, argv=args.argv)
    stem = "table1" if args.noise_scale == 1.0 else f"table1_noise{args.noise_scale:g}"
    print((out / f"{stem}.md").read_text(), end="")
    missing = results["missing"]
    print(f"wrote {out / (stem + '.md')}, {out / (stem + '.png')} and the results JSON"
          + (f"; {len(missing)} runs not finished yet" if missing else ""))
    return 0


def _report_args(args: argparse.Namespace) -> list[str]:
    """The options of this ``ndp-il report`` (without ``--plan``), for the plan's stage 3."""
    listed = {"--tasks": args.tasks, "--models": args.models, "--train-seeds": args.train_seeds}
    single = {"--grid": args.grid, "--demos": args.demos, "--demo-episodes": args.demo_episodes,
              "--seed": args.seed, "--episodes": args.episodes, "--eval-seed": args.eval_seed,
              "--epochs": args.epochs, "--batch-size": args.batch_size, "--jobs": args.jobs,
              "--videos": args.videos, "--noise-scale": f"{args.noise_scale:g}"}
    words = [w for option, values in listed.items() for w in (option, *map(str, values))]
    words += [w for option, value in single.items() for w in (option, str(value))]
    if args.stop_at_success:
        words.append("--stop-at-success")
    return [*words, "--no-progress"]


def _write_plan(args: argparse.Namespace, settings) -> int:
    """``--plan DIR``: the grid as stage files for a batch system; nothing is run."""
    from ndp_il.core.atomic import FOLDER, atomic_output, check_output
    from ndp_il.studies.table1 import (
        check_existing_demos,
        check_grid_settings,
        plan_runs,
        write_plan,
    )

    if args.no_run:
        raise NdpError("--plan writes the commands of a run: it contradicts --no-run")
    plan = Path(args.plan)
    if plan.exists() or plan.is_symlink():
        raise NdpError(f"--plan {plan} exists: give a new folder (a plan is written whole)")
    check_output(plan, kind=FOLDER, option_name="plan")
    check_existing_demos(settings, args.tasks)
    check_grid_settings(settings, record=True)  # every machine's steps then agree with it
    runs = plan_runs(args.tasks, args.models, args.train_seeds)
    with atomic_output(plan, kind=FOLDER) as tmp:
        tmp.mkdir()
        stage1, stage2, _ = write_plan(settings, runs, _report_args(args), tmp, plan)
    print(f"wrote {plan}: stage 1 {len(stage1)} lines (demonstrations, expert scores), stage 2 "
          f"{len(stage2)} lines (training runs), stage 3 the report; submit with "
          f"{plan / 'slurm.sh'}, or run each line with {plan / 'run_line.sh'} FILE N")
    return 0
