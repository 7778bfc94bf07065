"""The robot imitation study in full: Table 1 and the studies beyond the paper, resumable.

Every study is a grid of :mod:`ndp_il.studies.table1` steps (collect, train, evaluate), each skipped
when its output exists, so a study that stops anywhere continues where it stopped:

- ``table1``: ``ndp-il report`` (5 tasks x mlp / ndp / cnn-dmp x 3 training seeds, 100
  demonstrations, 100 evaluation episodes from seed 1000000, the expert on the same seeds);
- ``data-efficiency``: NN (mlp) vs NDP trained on the first 10 / 30 / 100 demonstrations
  (the 100 are the table1 runs; the smaller sets are collected with the same seeds, so they
  are nested), 3 training seeds, the same number of gradient steps at every size (epochs
  scaled by 100 / n), on the first ``--efficiency-episodes`` (50) of the table1 evaluation
  episodes, the 100-demonstration runs scored on the same ones;
- ``k-sweep``: NDP with replanning horizon k in {1, 5, 10, 25, T} (T = the episode length)
  on *validation* seeds (30 episodes from 500000, disjoint from demonstrations and
  evaluation); the k with the highest validation success (ties: the smaller k) is the task's
  default (``TaskSpec.default_k`` in ``ndp_il.envs.registry``), so evaluation seeds never choose it;
- ``robustness``: the table1 NN and NDP checkpoints and the expert on a harder start
  distribution, twice the cube / bin / object / goal position noise (``--noise-scale 2``).

data-efficiency and robustness end Meta-World evaluation episodes at their first success
(``--stop-at-success``: the same success rates, about 3x faster).

Usage::

    python tools/run_table1.py table1 [--out runs/table1] [--jobs 2]
    python tools/run_table1.py data-efficiency [--out runs/data_efficiency]
    python tools/run_table1.py k-sweep [--out runs/choose_k]
    python tools/run_table1.py robustness [--table1 runs/table1]
    python tools/run_table1.py all

Each writes a markdown table and a PNG into its folder (``table1.md``/``.png``,
``data_efficiency.md``/``.png``, ``k_sweep.md``/``.png`` + ``chosen_k.json``,
``robustness.md``/``.png``) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ndp_il.envs.registry import task_spec
from ndp_il.studies.study_steps import write_text
from ndp_il.studies.table1 import (
    COST_ORDER,
    MODEL_LABELS,
    TASKS,
    Grid,
    StudySettings,
    collect_rows,
    expert_rates,
    plan_runs,
    plot_bars,
    summarise,
    write_report,
)

DEMO_COUNTS = (10, 30, 100)
K_VALUES = ("1", "5", "10", "25", "T")


def table1(args: argparse.Namespace) -> str:
    """The paper's Table 1 grid and its report."""
    settings = StudySettings(out=Path(args.table1), demos=Path(args.demos), jobs=args.jobs,
                             epochs=args.epochs)
    runs = plan_runs(args.tasks, ["mlp", "ndp", "cnn-dmp"], args.seeds)
    Grid(settings).run(runs)
    write_report(settings, runs, ["mlp", "ndp", "cnn-dmp"])
    return (Path(args.table1) / "table1.md").read_text()


def efficiency_rows(args: argparse.Namespace, runs: list, count: int) -> list[dict]:
    """Train / evaluate ``runs`` on the first ``count`` demonstrations; their rows."""
    import numpy as np

    if count == 100:  # the table1 runs, scored on the same first episodes as the others
        settings = StudySettings(out=Path(args.table1), demos=Path(args.demos),
                                 jobs=args.jobs, epochs=args.epochs)
        Grid(settings).run(runs, experts=False, videos=False, progress=False)
        rows = []
        for run in runs:
            report = json.loads((Path(args.table1) / run.task /
                                 f"{run.name}.eval.json").read_text())
            first = report["per_episode"][:args.efficiency_episodes]
            rows.append({"task": run.task, "model": run.model, "seed": run.seed,
                         "demos": count, "episodes": len(first),
                         "success_rate": float(np.mean([e["success"] for e in first]))})
        return rows
    # the same number of gradient steps as the 100-demonstration runs: with the epochs
    # fixed, 10 demonstrations would get a tenth of the updates and under-training would
    # pass for data inefficiency
    epochs = round(args.epochs * 100 / count)
    settings = StudySettings(out=Path(args.out) / f"n{count}",
                             demos=Path(f"{args.demos}_n{count}"), demo_episodes=count,
                             jobs=args.jobs, epochs=epochs, stop_at_success=True,
                             episodes=args.efficiency_episodes, videos=0)
    Grid(settings).run(runs, experts=False, videos=False)
    return [{**row, "demos": count} for row in collect_rows(settings, runs)[0]]


def data_efficiency(args: argparse.Namespace) -> str:
    """NN vs NDP at 10 / 30 / 100 demonstrations: table and PNG."""
    import numpy as np
    from matplotlib.figure import Figure

    models = ["mlp", "ndp"]
    rows = []
    # task by task, the fast ones first: a stopped study has whole tasks done
    for task in sorted(args.tasks, key=lambda t: -COST_ORDER.index(t)):
        runs = plan_runs([task], models, args.seeds)
        for count in DEMO_COUNTS:
            rows += efficiency_rows(args, runs, count)
    lines = ["| task | " + " | ".join(f"{MODEL_LABELS[m]} n={n}" for m in models
                                      for n in DEMO_COUNTS) + " |",
             "|---|" + "---:|" * (len(models) * len(DEMO_COUNTS))]
    fig = Figure(figsize=(3.0 * len(args.tasks), 3.2))
    axes = fig.subplots(1, len(args.tasks), squeeze=False)[0]
    for ax, task in zip(axes, args.tasks, strict=True):
        cells = []
        for model in models:
            means, stds = [], []
            for count in DEMO_COUNTS:
                rates = [r["success_rate"] for r in rows
                         if r["task"] == task and r["model"] == model and r["demos"] == count]
                means.append(float(np.mean(rates)))
                stds.append(float(np.std(rates)))
                cells.append(f"{means[-1]:.2f} +- {stds[-1]:.2f}")
            ax.errorbar(DEMO_COUNTS, means, yerr=stds, marker="o", capsize=3,
                        label=MODEL_LABELS[model])
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
        ax.set(xscale="log", xticks=DEMO_COUNTS, xticklabels=[str(n) for n in DEMO_COUNTS],
               ylim=(0, 1.05), title=task, xlabel="demonstrations")
    axes[0].set_ylabel("success rate (mean +- std, 3 seeds)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "data_efficiency.png", dpi=110)
    table = "\n".join(lines) + "\n"
    write_text(out / "data_efficiency.md", table)
    write_text(out / "results.json", json.dumps(rows, indent=2))
    return table


def k_sweep(args: argparse.Namespace) -> str:
    """NDP's replanning horizon on validation seeds: table, PNG and the chosen k per task."""
    settings = StudySettings(out=Path(args.k_out), demos=Path(args.demos), jobs=args.jobs,
                             epochs=args.epochs, episodes=30, eval_seed=500_000, videos=0)
    ks = {t: [task_spec(t).max_steps if k == "T" else int(k) for k in K_VALUES] for t in args.tasks}
    runs = plan_runs(args.tasks, ["ndp"], [0], k_values=ks)
    Grid(settings).run(runs, experts=False, videos=False)
    rows, _ = collect_rows(settings, runs)
    for row in rows:
        row["k_label"] = "T" if row["k"] == task_spec(row["task"]).max_steps else str(row["k"])
    summary = summarise(rows, key="k_label")
    chosen = {}
    lines = ["| task | " + " | ".join(f"k={k}" for k in K_VALUES) + " | chosen k |",
             "|---|" + "---:|" * (len(K_VALUES) + 1)]
    for task in args.tasks:
        rates = {k: summary[task][k]["mean"] for k in K_VALUES}
        best = max(rates.values())
        label = next(k for k in K_VALUES if rates[k] == best)  # ties: the smaller k
        chosen[task] = task_spec(task).max_steps if label == "T" else int(label)
        lines.append(f"| {task} | " + " | ".join(f"{rates[k]:.2f}" for k in K_VALUES) +
                     f" | {chosen[task]} |")
    out = Path(args.k_out)
    plot_bars(summary, list(K_VALUES), out / "k_sweep.png",
              title="NDP validation success by replanning horizon k (T = episode)",
              labels={k: f"k={k}" for k in K_VALUES})
    table = "\n".join(lines) + "\n"
    write_text(out / "k_sweep.md", table)
    write_text(out / "chosen_k.json", json.dumps(chosen, indent=2))
    return table


def robustness(args: argparse.Namespace) -> str:
    """Table1's NN / NDP checkpoints and the expert at twice the start noise."""
    models = ["mlp", "ndp"]
    runs = plan_runs(args.tasks, models, args.seeds)
    base = StudySettings(out=Path(args.table1), demos=Path(args.demos), jobs=args.jobs,
                         epochs=args.epochs)
    hard = StudySettings(out=Path(args.table1), demos=Path(args.demos), jobs=args.jobs,
                         epochs=args.epochs, noise_scale=2.0, stop_at_success=True)
    Grid(hard).run(runs, videos=False)
    write_report(hard, runs, models)
    summaries = {scale: summarise(collect_rows(s, runs)[0])
                 for scale, s in ((1, base), (2, hard))}
    experts = {scale: expert_rates(s, args.tasks) for scale, s in ((1, base), (2, hard))}
    lines = ["| task | expert 1x | expert 2x | " + " | ".join(
        f"{MODEL_LABELS[m]} {s}x" for m in models for s in (1, 2)) + " |",
        "|---|---:|---:|" + "---:|" * (2 * len(models))]
    combined: dict[str, dict] = {}
    for task in args.tasks:
        cells = [f"{experts[s].get(task, float('nan')):.2f}" for s in (1, 2)]
        for model in models:
            for scale in (1, 2):
                cell = summaries[scale][task][model]
                cells.append(f"{cell['mean']:.2f} +- {cell['std']:.2f}")
                combined.setdefault(task, {})[f"{model} {scale}x"] = cell
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    groups = [f"{m} {s}x" for m in models for s in (1, 2)]
    plot_bars(combined, groups, Path(args.table1) / "robustness.png",
              title="success at the trained (1x) and twice the (2x) start noise",
              labels={g: g.replace("mlp", "NN").replace("ndp", "NDP") for g in groups})
    table = "\n".join(lines) + "\n"
    write_text(Path(args.table1) / "robustness.md", table)
    return table


STUDIES = {"table1": table1, "data-efficiency": data_efficiency, "k-sweep": k_sweep,
           "robustness": robustness}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=(*STUDIES, "all"))
    parser.add_argument("--table1", default="runs/table1", help="folder of the table1 grid")
    parser.add_argument("--out", default="runs/data_efficiency",
                        help="folder of the data-efficiency grids")
    parser.add_argument("--k-out", default="runs/choose_k", help="folder of the k sweep")
    parser.add_argument("--demos", default="datasets/demos", help="folder of <task> datasets")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, default=71)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--efficiency-episodes", type=int, default=50,
                        help="evaluation episodes of the data-efficiency runs (the first of "
                             "the table1 seeds, so the 100-demonstration point is the table1 "
                             "runs scored on the same episodes)")
    args = parser.parse_args(argv)
    began = time.perf_counter()
    for name in STUDIES if args.study == "all" else [args.study]:
        print(f"== {name}", flush=True)
        print(STUDIES[name](args), flush=True)
    print(f"total {time.perf_counter() - began:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
