"""``ndp-il dagger``: DAgger with a task's expert (:mod:`ndp_il.studies.dagger`)."""

from __future__ import annotations

import argparse

from ndp_il.cli.args import add_output, add_seed, announce, float_in, int_in
from ndp_il.core.atomic import FOLDER, OutputSpec
from ndp_il.envs.registry import task_names
from ndp_il.models.registry import check_model_name, model_names
from ndp_il.training.config import PREVIOUS_ACTIONS


def add_dagger(subparsers) -> argparse.ArgumentParser:
    """Declare ``ndp-il dagger``."""
    from ndp_il.studies.dagger import DaggerSettings

    d = DaggerSettings(model="mlp", task="pick")
    p = subparsers.add_parser(
        "dagger", help="DAgger: train, roll out, label with the expert, aggregate, retrain",
        description="DAgger (Ross et al. 2011): round 0 clones --demos expert episodes; each "
                    "further round rolls out the current policy (the expert executes a step "
                    "with probability beta, decaying), labels every visited state with the "
                    "expert's action, appends the episodes to one LeRobot dataset (--out/"
                    "dataset) and retrains from scratch on all of it. Each round's checkpoint "
                    "(--out/round_NNN) and validation success are kept (--out/dagger.json); "
                    "--resume continues a stopped run at its first unfinished step.")
    p.add_argument("--model", required=True,
                   help=f"robot policy: {' | '.join(model_names('robot'))}")
    p.add_argument("--task", required=True, help=" | ".join(task_names()))
    add_output(p, OutputSpec(FOLDER, inputs=("expert",), resume="resume",
                             default="runs/dagger/{task}-{model}"), "run folder")
    p.add_argument("--expert", default=None, help="expert folder (default: the shipped one)")
    p.add_argument("--rounds", type=int_in(0, 1000), default=d.rounds,
                   help=f"rounds after round 0 (default {d.rounds}; more on --resume)")
    p.add_argument("--episodes-per-round", type=int_in(1, 100_000),
                   default=d.episodes_per_round,
                   help=f"rolled-out episodes per round (default {d.episodes_per_round})")
    p.add_argument("--demos", type=int_in(1, 100_000), default=d.demos,
                   help=f"expert episodes of round 0 (default {d.demos})")
    p.add_argument("--beta", type=float_in(0.0, 1.0), default=d.beta,
                   help=f"share of steps the expert executes in round 1 (default {d.beta:g})")
    p.add_argument("--beta-decay", type=float_in(0.0, 1.0), default=d.beta_decay,
                   help=f"beta_k = beta * decay^(k-1) (default {d.beta_decay:g})")
    p.add_argument("--epochs", type=int_in(1, 1_000_000), default=d.epochs,
                   help=f"training epochs per round (default {d.epochs})")
    p.add_argument("--batch-size", type=int_in(1, 1_000_000), default=d.batch_size,
                   help=f"default {d.batch_size}")
    p.add_argument("--lr", type=float_in(0.0, 10.0, low_open=True), default=d.lr,
                   help=f"Adam step size (default {d.lr:g})")
    p.add_argument("--model-config", default=None,
                   help="model options as JSON or key=value pairs (as ndp-il train)")
    p.add_argument("--validation-episodes", type=int_in(0, 100_000),
                   default=d.validation_episodes,
                   help=f"episodes scoring each round on validation seeds from "
                        f"{d.validation_seed} (default {d.validation_episodes}; 0: none)")
    p.add_argument("--camera", default=None,
                   help="record this camera's frames too (for the image policies)")
    p.add_argument("--resume", action="store_true",
                   help="continue a stopped run (its settings; --rounds may grow)")
    p.add_argument("--previous-actions", choices=PREVIOUS_ACTIONS,
                   default=d.previous_actions,
                   help="the previous actions each round trains on: the executed ones (the "
                        "policy's own steps in its rollouts) or the expert's labels of the "
                        "frames before (ndp-il train --previous-actions; default "
                        f"{d.previous_actions})")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    add_seed(p)
    return p


def run_dagger(args: argparse.Namespace) -> int:
    """Run ``ndp-il dagger``."""
    from ndp_il.cli.train import _json_option

    check_model_name(args.model)
    announce(f"dagger {args.model} on {args.task}: loading torch, MuJoCo and the expert")
    from ndp_il.studies.dagger import DaggerSettings
    from ndp_il.studies.dagger import run_dagger as run

    settings = DaggerSettings(
        model=args.model, task=args.task, rounds=args.rounds,
        episodes_per_round=args.episodes_per_round, demos=args.demos, beta=args.beta,
        beta_decay=args.beta_decay, epochs=args.epochs, batch_size=args.batch_size,
        lr=args.lr, seed=args.seed, validation_episodes=args.validation_episodes,
        camera=args.camera, expert=args.expert,
        model_config=_json_option(args.model_config, "--model-config") or {},
        device=args.device, previous_actions=args.previous_actions)
    record = run(args.out, settings, resume=args.resume, overwrite=args.overwrite)
    for r in record["rounds"]:
        success = "-" if r["validation_success"] is None else f"{r['validation_success']:.2f}"
        print(f"round {r['round']}: beta {r['beta']:.3g}, {r['episodes']} episodes, "
              f"{r['expert_labelled_steps']} expert-labelled steps, validation success "
              f"{success}")
    print(f"final checkpoint {args.out}/{record['final_checkpoint']}; dataset "
          f"{args.out}/dataset; {args.out}/dagger.json, dagger_success.png")
    return 0
