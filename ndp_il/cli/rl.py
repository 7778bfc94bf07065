"""``ndp-il rl train``: NDP, PPO-multi or PPO trained from scratch with SB3's PPO.

Notation: ``s`` observation, ``a`` action, ``k`` control steps per plan (chunk), ``j`` the
sub-step index, success = the task's rule. A thin command over :func:`ndp_il.rl.training.train_rl`
(see docs/rl.md); registered in :mod:`ndp_il.cli` as ``COMMANDS["rl"] = (add_rl, run_rl)``.
Declaring it imports no torch.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from ndp_il.cli.args import add_output, add_seed, announce, float_in, int_in
from ndp_il.core.atomic import FOLDER, OutputSpec
from ndp_il.envs.registry import task_names

ALGO_NAMES = ("ndp", "ppo-multi", "ppo")
"""The ``--algo`` choices (:data:`ndp_il.rl.settings.ALGOS`, without importing torch)."""
DEVICE_NAMES = ("cpu", "cuda", "auto")
"""The ``--device`` choices."""
DMP_MODE_NAMES = ("full", "only_g", "learned_alpha")
"""The ``--dmp-mode`` choices (:data:`ndp_il.rl.settings.DMP_MODES`)."""
KERNEL_NAMES = ("gaussian", "linear", "multiquadric", "inverse_quadric", "inverse_multiquadric")
"""The ``--kernel`` choices (:data:`ndp_il.dmp.basis.KERNELS`)."""
HIDDEN_INTS = ("n_steps", "batch_size", "n_epochs", "checkpoint_every")
"""Test-size options (not shown in --help): SB3's rollout, minibatch, epochs, checkpoints."""


def add_rl(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il rl`` with its ``train`` action.

    Args:
        subparsers: The object returned by ``ArgumentParser.add_subparsers``.

    Returns:
        The ``rl`` parser (callers set ``run`` on it).
    """
    p = subparsers.add_parser("rl", help="reinforcement learning: NDP vs PPO-multi vs PPO",
                              description="The paper's PPO experiments (docs/rl.md).")
    actions = p.add_subparsers(dest="rl_action", metavar="{train,compare,ablate}")
    actions.required = True
    t = actions.add_parser("train", help="train NDP, PPO-multi or PPO from scratch with PPO",
                           description="SB3 PPO with the paper's settings; each control step "
                                       "is one PPO sample, NDP and PPO-multi plan every --k "
                                       "steps. Checkpoints, metrics.csv and settings.json go "
                                       "to --out (and TensorBoard scalars to OUT/tensorboard "
                                       "where tensorboard is installed); --resume continues "
                                       "a stopped run.")
    t.add_argument("--task", required=True, choices=task_names(), metavar="TASK",
                   help=" | ".join(task_names()))
    t.add_argument("--algo", required=True, choices=ALGO_NAMES, help=" | ".join(ALGO_NAMES))
    t.add_argument("--steps", type=int_in(1), default=1_000_000,
                   help="environment (control) steps in total")
    add_seed(t)
    add_output(t, OutputSpec(FOLDER, resume="resume",
                             default="outputs/rl/{task}_{algo}_seed{seed}"), "run folder")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its checkpoint (the same options)")
    t.add_argument("--k", type=int_in(1, 100), default=None,
                   help="control steps per plan (default 5; ppo: 1)")
    t.add_argument("--critic-heads", type=int_in(1, 100), default=None,
                   help="value heads: k (one per sub-step, default) or 1 (one shared value)")
    t.add_argument("--n-basis", type=int_in(1, 1000), default=None,
                   help="NDP: basis functions N (default: the task's)")
    t.add_argument("--m", type=int_in(1, 10_000), default=35,
                   help="NDP: Euler steps of the DMP per plan (default 35)")
    t.add_argument("--alpha-z", type=float_in(0.0, 1000.0), default=None,
                   help="NDP: DMP stiffness alpha_z (default: the task's)")
    t.add_argument("--kernel", choices=KERNEL_NAMES, default="gaussian",
                   help="NDP: radial basis kind (default gaussian)")
    t.add_argument("--dmp-mode", choices=DMP_MODE_NAMES, default="full",
                   help="NDP: full; only_g (w = 0, only the goal learned); learned_alpha "
                        "(alpha_z learned)")
    t.add_argument("--fresh-reward", action="store_true",
                   help="sub-step rewards read the live world, not the chunk-start one")
    t.add_argument("--eval-every", type=int_in(0), default=20_000,
                   help="validate the deterministic policy every N environment steps "
                        "(default 20000; 0: never) into eval.csv")
    t.add_argument("--eval-episodes", type=int_in(1, 100_000), default=20,
                   help="validation episodes (seeds 2000000 + i; default 20)")
    t.add_argument("--device", choices=DEVICE_NAMES, default="cpu", help="torch device")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    for name in HIDDEN_INTS:
        t.add_argument("--" + name.replace("_", "-"), type=int_in(1), default=None,
                       help=argparse.SUPPRESS)
    t.add_argument("--max-steps", type=int_in(1), default=None, help=argparse.SUPPRESS)
    c = actions.add_parser("compare", help="the grid tasks x algorithms x seeds, its curves "
                                           "and table (the paper's Figure 4)",
                           description="Train every task x algorithm x training seed with "
                                       "`rl train` (validated every --eval-every steps), score "
                                       "each final policy with `ndp-il eval`, and write "
                                       "rl_curves.png, rl_table.md and results.json into "
                                       "--grid. Resumable: finished runs are never redone.")
    _add_grid_options(c, TASKS)
    c.add_argument("--algos", nargs="+", choices=ALGO_NAMES, default=list(ALGO_NAMES),
                   help="algorithms (default: all three)")
    a = actions.add_parser("ablate", help="NDP ablations over N, k, m, kernel, learned alpha, "
                                          "goal only, critic heads (the paper's Figure 5)",
                           description="The grid of `rl compare` for NDP only, each run "
                                       "varying one dimension from the default NDP; writes "
                                       "rl_ablate_<dimension>.png, rl_ablation.md and "
                                       "results.json into --grid.")
    _add_grid_options(a, ("throw", "push"))
    a.add_argument("--vary", nargs="+", choices=ABLATION_NAMES, default=list(ABLATION_NAMES),
                   help="dimensions varied, one at a time (default: all)")
    a.add_argument("--dry-run", action="store_true",
                   help="list the runs (one varied option each) and run nothing")
    return p


ABLATION_NAMES = ("n_basis", "k", "m", "kernel", "learned_alpha", "goal_only", "critic_heads")
"""The ``rl ablate --vary`` choices (:data:`ndp_il.studies.rl_compare.DIMENSIONS`)."""
TASKS = ("throw", "pick", "push", "soccer", "faucet")
"""The paper's five RL tasks (``rl compare``'s default)."""


def _add_grid_options(p: argparse.ArgumentParser, tasks) -> None:
    """The options ``rl compare`` and ``rl ablate`` share."""
    p.add_argument("--grid", required=True,
                   help="folder of the grid: created, or continued where it stopped")
    p.add_argument("--tasks", nargs="+", choices=task_names(), default=list(tasks),
                   metavar="TASK", help=f"tasks (default: {' '.join(tasks)})")
    p.add_argument("--seeds", type=int_in(0, 2**31 - 1), nargs="+", default=[0, 1, 2],
                   help="training seeds (default 0 1 2)")
    p.add_argument("--steps", type=int_in(1), default=1_000_000,
                   help="environment steps per run (default 1000000)")
    p.add_argument("--eval-every", type=int_in(1), default=20_000,
                   help="validation every N environment steps (default 20000)")
    p.add_argument("--eval-episodes", type=int_in(1, 100_000), default=20,
                   help="validation episodes, seeds 2000000 + i (default 20)")
    p.add_argument("--episodes", type=int_in(1, 100_000), default=100,
                   help="final evaluation episodes per run (default 100)")
    add_seed(p, default=1_000_000,
             help_text="seed of the first final evaluation episode (default 1000000, Table "
                       "1's; must be disjoint from the validation seeds)")
    p.add_argument("--jobs", type=int_in(1, 256), default=2,
                   help="runs (processes) at a time (default 2)")
    p.add_argument("--no-run", action="store_true",
                   help="only write the report from the finished runs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--plan", default=None, metavar="DIR",
                   help="run nothing: write the grid into DIR as shell lines (stage1.txt: a "
                        "line per run, stage2.txt: the report), a line runner and a SLURM "
                        "job-array submitter (slurm.sh); a new folder")
    for name in (*HIDDEN_INTS[:3], "max_steps"):
        p.add_argument("--" + name.replace("_", "-"), type=int_in(1), default=None,
                       help=argparse.SUPPRESS)


def run_rl(args: argparse.Namespace) -> int:
    """Run ``ndp-il rl train``, ``rl compare`` or ``rl ablate``.

    Args:
        args: Parsed arguments of :func:`add_rl`.

    Returns:
        The exit status (0).
    """
    if args.rl_action in ("compare", "ablate"):
        return run_grid(args)
    announce(f"rl train {args.algo} {args.task}: loading Stable-Baselines3 and MuJoCo")
    from ndp_il.rl.training import train_rl

    options = {name: getattr(args, name) for name in HIDDEN_INTS
               if getattr(args, name) is not None}
    env_kwargs = {"max_steps": args.max_steps} if args.max_steps is not None else None
    result = train_rl(args.task, args.algo, args.steps, args.seed, Path(args.out),
                      resume=args.resume, overwrite=args.overwrite,
                      progress=not args.no_progress, command=shlex.join(["ndp-il", *args.argv]),
                      env_kwargs=env_kwargs, k=args.k, critic_heads=args.critic_heads,
                      n_basis=args.n_basis, m=args.m, alpha_z=args.alpha_z,
                      kernel=args.kernel, dmp_mode=args.dmp_mode,
                      fresh_reward=args.fresh_reward, device=args.device,
                      eval_every=args.eval_every, eval_episodes=args.eval_episodes, **options)
    row = result["metrics"]
    tail = (f": success {row['success_rate']}, mean return {row['mean_return']}, loss "
            f"{row.get('loss', '')}" if row else "")
    print(f"wrote {args.out} ({result['steps']} steps, {result['updates']} updates){tail}")
    return 0


def _grid_args(args: argparse.Namespace) -> list[str]:
    """This grid command's words (without ``--plan``), for the plan's report stage."""
    listed = {"--tasks": args.tasks, "--seeds": args.seeds}
    listed.update({"--algos": args.algos} if args.rl_action == "compare"
                  else {"--vary": args.vary})
    single = {"--grid": args.grid, "--steps": args.steps, "--eval-every": args.eval_every,
              "--eval-episodes": args.eval_episodes, "--episodes": args.episodes,
              "--seed": args.seed, "--jobs": args.jobs}
    single.update({"--" + n.replace("_", "-"): getattr(args, n)
                   for n in (*HIDDEN_INTS[:3], "max_steps") if getattr(args, n) is not None})
    words = ["rl", args.rl_action]
    words += [w for option, values in listed.items() for w in (option, *map(str, values))]
    words += [w for option, value in single.items() for w in (option, str(value))]
    return [*words, "--no-progress"]


def run_grid(args: argparse.Namespace) -> int:
    """Run ``ndp-il rl compare`` / ``rl ablate`` (:mod:`ndp_il.studies.rl_compare`)."""
    from ndp_il.cli.report import check_grid_folder
    from ndp_il.core.errors import NdpError

    validation = 2_000_000  # ndp_il.rl.acting.VALIDATION_SEED, without importing torch
    if args.seed < validation + args.eval_episodes and validation < args.seed + args.episodes:
        raise NdpError(f"--seed {args.seed} with --episodes {args.episodes} overlaps the "
                       f"validation seeds {validation}..{validation + args.eval_episodes - 1}: "
                       f"the final evaluation must use unseen starts")
    if args.plan is not None and args.no_run:
        raise NdpError("--plan writes the commands of a run: it contradicts --no-run")
    dry = getattr(args, "dry_run", False)
    if not dry:
        check_grid_folder(args.grid)
    from ndp_il.core.atomic import FOLDER, atomic_output, check_output, lock_output
    from ndp_il.studies.rl_compare import (
        RLGrid,
        RLGridSettings,
        check_grid_settings,
        plan_ablation,
        plan_compare,
        write_plan,
        write_report,
    )

    hidden = {n: getattr(args, n) for n in (*HIDDEN_INTS[:3], "max_steps")
              if getattr(args, n) is not None}
    settings = RLGridSettings(out=Path(args.grid), study=args.rl_action, steps=args.steps,
                              eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                              episodes=args.episodes, eval_seed=args.seed, jobs=args.jobs,
                              hidden=hidden)
    if args.rl_action == "compare":
        runs, groups = plan_compare(args.tasks, args.algos, args.seeds), list(args.algos)
    else:
        runs, groups = plan_ablation(args.tasks, args.vary, args.seeds), list(args.vary)
    if dry:
        for run in runs:
            varied = " ".join(run.options) or "(the default NDP)"
            print(f"{run.task}/{run.name}: {varied}")
        print(f"{len(runs)} runs")
        return 0
    if args.plan is not None:
        plan = Path(args.plan)
        if plan.exists() or plan.is_symlink():
            raise NdpError(f"--plan {plan} exists: give a new folder (a plan is written whole)")
        check_output(plan, kind=FOLDER, option_name="plan")
        check_grid_settings(settings, record=True)  # every machine's steps then agree with it
        with atomic_output(plan, kind=FOLDER) as tmp:
            tmp.mkdir()
            stage1, _ = write_plan(settings, runs, _grid_args(args), tmp, plan)
        print(f"wrote {plan}: stage 1 {len(stage1)} lines (training runs and their "
              f"evaluation), stage 2 the report; submit with {plan / 'slurm.sh'}, or run each "
              f"line with {plan / 'run_line.sh'} FILE N")
        return 0
    check_grid_settings(settings, record=not args.no_run)
    out = Path(args.grid)
    if not args.no_run:
        announce(f"rl {args.rl_action}: {len(runs)} runs in {out}, {args.jobs} at a time")
    with lock_output(out, "--grid"):
        if not args.no_run:
            RLGrid(settings).run(runs, progress=not args.no_progress)
        results = write_report(settings, runs, groups, argv=args.argv)
    table = "rl_table.md" if args.rl_action == "compare" else "rl_ablation.md"
    print((out / table).read_text(), end="")
    partial = (f"; {results['finished']} of {results['total']} runs finished"
               if results["missing"] else "")
    print(f"wrote {', '.join(str(out / n) for n in results['written'])}{partial}")
    return 0
