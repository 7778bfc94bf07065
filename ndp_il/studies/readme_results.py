"""The README's result tables, rendered from the committed results files they quote.

Each table in ``README.md`` sits between two markers naming its results file::

    <!-- results: table1 docs/results/table1.json -->
    | task | expert | NN | NDP | ... |
    <!-- end results -->

:func:`render` builds a table's lines from its file (mean +- std over training seeds, two
decimals, the highest model mean per task in bold) and a line naming the commit, command and
machine that measured it; ``tools/update_readme_results.py`` rewrites the blocks and
``tests/test_docs.py`` checks that every block equals its rendering, so the README cannot
drift from what was measured.
"""

from __future__ import annotations

import json
import re
import textwrap
from collections.abc import Callable
from pathlib import Path

from ndp_il.core.errors import NdpError

MARKER = re.compile(r"<!-- results: (?P<kind>[a-z0-9_]+) (?P<path>\S+) -->\n"
                    r"(?P<body>.*?)<!-- end results -->", re.S)
"""One results block of the README: its kind, its results file and its lines."""

TABLE1_MODELS = (("mlp", "NN"), ("ndp", "NDP"), ("cnn-dmp", "CNN-DMP"))
"""The Table 1 columns: the grid's model name and the paper's label."""
PAPER_TASK_ORDER = ("throw", "pick", "push", "soccer", "faucet")
"""The paper's row order; other tasks follow in their results file's order."""


def _mean_std(cell: dict | None, bold: bool) -> str:
    if cell is None:
        return "-"
    mean = f"**{cell['mean']:.2f}**" if bold else f"{cell['mean']:.2f}"
    return f"{mean} +- {cell['std']:.2f}"


def _short(commit: str | None) -> str:
    return commit[:7] if commit else "an uncommitted checkout"


def render_table1(results: dict) -> str:
    """The README's Table 1 from a ``ndp-il report`` ``results.json``."""
    summary, experts, paper = results["summary"], results["experts"], results.get("paper", {})
    models = [(m, label) for m, label in TABLE1_MODELS
              if any(m in cells for cells in summary.values())]
    lines = ["| task | expert | " + " | ".join(label for _, label in models) +
             " | paper NN | paper NDP |",
             "|---|---:|" + "---:|" * (len(models) + 2)]
    tasks = sorted(summary, key=lambda t: PAPER_TASK_ORDER.index(t)
                   if t in PAPER_TASK_ORDER else len(PAPER_TASK_ORDER))
    for task in tasks:
        cells = summary[task]
        means = [round(cells[m]["mean"], 2) for m, _ in models if m in cells]
        best = max(means) if means else None
        row = [_mean_std(cells.get(m), m in cells and round(cells[m]["mean"], 2) == best)
               for m, _ in models]
        expert = f"{experts[task]:.2f}" if task in experts else "-"
        known = paper.get(task)
        paper_cells = (["-", "-"] if known is None else
                       [f"{known[m][0]:.3f} +- {known[m][1]:.3f}" for m in ("nn", "ndp")])
        lines.append(f"| {task} | {expert} | " + " | ".join(row + paper_cells) + " |")
    seeds = sorted({r["seed"] for r in results["runs"]})
    record = results.get("provenance") or {}
    missing = results.get("missing") or []
    lines += ["", *_wrapped(f"Training seeds {', '.join(map(str, seeds))}; measured at "
                            f"{_commits_of(results, record, models)} by "
                            f"`{record.get('command')}` on {record.get('machine')}" +
                            (f"; {len(missing)} runs not finished" if missing else "") + ".")]
    return "\n".join(lines) + "\n"


def _commits_of(results: dict, record: dict, models: list[tuple[str, str]]) -> str:
    """``commit X`` or, where the runs span commits, which models ran at which commit."""
    by_commit: dict[str, list[str]] = {}
    for model, label in models:
        for commit in sorted({r.get("commit") or "" for r in results["runs"]
                              if r.get("model") == model}):
            by_commit.setdefault(commit, []).append(label)
    if len(by_commit) <= 1:
        commits = results.get("commits") or [record.get("commit")]
        return f"commit {', '.join(_short(c) for c in commits)}"
    return "commits " + ", ".join(f"{_short(c or None)} ({', '.join(labels)})"
                                  for c, labels in by_commit.items())


def _wrapped(text: str) -> list[str]:
    """A provenance sentence as README lines of at most 100 characters."""
    return textwrap.wrap(text, width=100, break_long_words=False, break_on_hyphens=False)


TABLE2_MODELS = (("ndp", "NDP"), ("cnn", "CNN"), ("cnn-dmp", "CNN-DMP"))
"""The Table 2 rows: the model name and the paper's label."""


def render_table2(results: dict) -> str:
    """The README's Table 2 from ``tools/run_table2.py``'s ``results.json`` (test px^2)."""
    summary = results["summary"]
    lines = ["| model | ours | paper |", "|---|---:|---:|"]
    for model, label in TABLE2_MODELS:
        if model in summary:
            cell = summary[model]
            paper = cell.get("paper_test_px2")
            ours = (f"{cell['mean']:.2f}" if cell.get("n", 2) == 1 else  # one seed: no spread
                    f"{cell['mean']:.2f} +- {cell['std']:.2f}")
            lines.append(f"| {label} | {ours} | {'-' if paper is None else f'{paper:.2f}'} |")
    record = results.get("provenance") or {}
    seeds = (results.get("settings") or {}).get("seeds", [])
    trained = [commits for cell in summary.values() for commits in cell.get("trained_at", [])]
    known = list(dict.fromkeys(c for commits in trained for c in commits))
    unknown = sum(1 for commits in trained if not commits)
    where = ""
    if known:
        where = f"trained at commit{'s' * (len(known) > 1)} " + ", ".join(map(_short, known))
        if unknown:
            where += (f" ({unknown} checkpoints from before checkpoints recorded their "
                      f"commit)")
        where += "; "
    lines += ["", *_wrapped(f"Training seeds {', '.join(map(str, seeds))}; {where}measured at "
                            f"commit {_short(record.get('commit'))} by "
                            f"`{record.get('command')}` on {record.get('machine')}.")]
    return "\n".join(lines) + "\n"


RL_ALGOS = (("ppo", "PPO"), ("ppo-multi", "PPO-multi"), ("ndp", "NDP"))
"""The RL comparison's columns: ``rl compare``'s algorithm names and their labels."""


def _seed_cell(stats: dict | None, bold: bool = False) -> str:
    """``mean +- std`` over seeds, the mean alone for one seed, ``-`` for none."""
    if stats is None:
        return "-"
    mean = f"**{stats['mean']:.2f}**" if bold else f"{stats['mean']:.2f}"
    return mean if stats.get("n", 2) == 1 else f"{mean} +- {stats['std']:.2f}"


def render_rl(results: dict) -> str:
    """The README's RL comparison from ``ndp-il rl compare``'s ``results.json``.

    Final success and the area under the validation curve per task and algorithm (``-``: no
    finished run), the best mean of each in bold; the grid's budget, seeds and how many of its
    runs are finished.
    """
    summary, settings = results["summary"], results.get("settings") or {}
    algos = list(RL_ALGOS)  # every algorithm, "-" where the grid has no finished run yet
    header = [f"{label} final" for _, label in algos] + [f"{label} AUC" for _, label in algos]
    lines = ["| task | seeds | " + " | ".join(header) + " |",
             "|---|---|" + "---:|" * len(header)]
    tasks = sorted(summary, key=lambda t: PAPER_TASK_ORDER.index(t)
                   if t in PAPER_TASK_ORDER else len(PAPER_TASK_ORDER))
    for task in tasks:
        cells = summary[task]
        row = []
        for key in ("final", "auc"):
            stats = [(cells.get(a) or {}).get(key) for a, _ in algos]
            best = max((round(c["mean"], 2) for c in stats if c), default=None)
            row += [_seed_cell(c, c is not None and round(c["mean"], 2) == best)
                    for c in stats]
        seeds = sorted({seed for a, _ in algos for seed in (cells.get(a) or {}).get("seeds", [])})
        lines.append(f"| {task} | {', '.join(map(str, seeds))} | " + " | ".join(row) + " |")
    record = results.get("provenance") or {}
    steps = settings.get("steps")
    finished, total = results.get("finished"), results.get("total")
    partial = (f"; partial: {finished} of {total} runs of the grid finished"
               if finished is not None and total is not None and finished < total else "")
    if partial and results.get("in_progress"):
        from ndp_il.studies.rl_compare import steps_label

        partial += " (in progress: " + ", ".join(
            f"{r['run']} at {steps_label(r['checkpoint_steps'])} of "
            f"{steps_label(r['steps'])} steps" for r in results["in_progress"]) + ")"
    commits = results.get("commits") or [record.get("commit")]
    lines += ["", *_wrapped(
        f"{steps:,} environment steps per run; final success on {settings.get('episodes')} "
        f"evaluation episodes, AUC = mean validation success over training; measured at commit "
        f"{', '.join(_short(c) for c in commits)} by `{record.get('command')}` on "
        f"{record.get('machine')}{partial}.")]
    return "\n".join(lines) + "\n"


RENDERERS: dict[str, Callable[[dict], str]] = {"table1": render_table1, "table2": render_table2,
                                               "rl": render_rl}
"""How each kind of results block is rendered from its results file."""


def blocks(readme: str) -> list[re.Match]:
    """The results blocks of a README's text."""
    return list(MARKER.finditer(readme))


def render(kind: str, path: Path) -> str:
    """The lines of a ``kind`` block from the results file at ``path``."""
    if kind not in RENDERERS:
        raise NdpError(f"unknown results block {kind!r}; known: {', '.join(RENDERERS)}")
    try:
        results = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise NdpError(f"results file {path}: {err}") from None
    return RENDERERS[kind](results)


def updated(readme: str, root: Path) -> str:
    """``readme`` with every results block rendered again from its file (under ``root``)."""
    def again(found: re.Match) -> str:
        body = render(found["kind"], root / found["path"])
        return f"<!-- results: {found['kind']} {found['path']} -->\n{body}<!-- end results -->"

    return MARKER.sub(again, readme)
