"""The robot imitation study: ``ndp-il report`` runs, resumes and reports; harder starts."""

from __future__ import annotations

import json
import shlex
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ndp_il.cli import main
from ndp_il.core.errors import NdpError
from ndp_il.envs.registry import make_env
from ndp_il.studies.table1 import (
    PAPER,
    StudySettings,
    plan_runs,
    summarise,
    table1_markdown,
    targets,
)


def one_line_error(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.replace("\r", "\n")
    return code, [line for line in err.splitlines() if line.strip() and "%|" not in line]


def _start_positions(task: str, noise_scale: float, n: int = 60) -> np.ndarray:
    env = make_env(task, noise_scale=noise_scale)
    rows = []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        base = env.unwrapped
        if task == "throw":
            rows.append(np.r_[base.cube_pos[:2], base.bin_pos[:2]])
        elif task == "pick":
            rows.append(base.cube_pos[:2])
        else:  # Meta-World: object and goal positions in the observation
            rows.append(obs[[4, 5, 36, 37]])
    env.close()
    return np.asarray(rows)


@pytest.mark.slow
@pytest.mark.parametrize("task", ["throw", "pick", "push"])
def test_noise_scale_two_doubles_every_start_range(task):
    base, hard = _start_positions(task, 1.0), _start_positions(task, 2.0)
    base_span, hard_span = np.ptp(base, axis=0), np.ptp(hard, axis=0)
    assert np.all(base_span > 0)
    if task == "push":  # Meta-World redraws a goal too close to the puck: not draw for draw
        assert np.all((hard_span / base_span > 1.7) & (hard_span / base_span < 2.3))
        return
    # the same seeds draw the same uniform numbers: each offset from the centre doubles
    centre = 2 * base - hard
    np.testing.assert_allclose(np.ptp(centre, axis=0), 0.0, atol=1e-9)


def test_noise_scale_one_is_the_task_itself():
    from gymnasium.utils import seeding

    from ndp_il.envs.jaco import BIN_START, CUBE_START

    env = make_env("throw", noise_scale=1.0)
    env.reset(seed=3)
    rng, _ = seeding.np_random(3)  # the task's own draws: cube +-3 cm, bin +-5 / +-10 cm
    cube = np.asarray(CUBE_START[:2]) + rng.uniform(-1, 1, 2) * 0.03
    bin_xy = np.asarray(BIN_START[:2]) + rng.uniform(-1, 1, 2) * np.array([0.05, 0.10])
    np.testing.assert_allclose(env.unwrapped.cube_pos[:2], cube, atol=1e-9)
    np.testing.assert_allclose(env.unwrapped.bin_pos[:2], bin_xy, atol=1e-12)


def test_a_negative_noise_scale_is_refused(capsys):
    with pytest.raises(NdpError, match="noise scale"):
        make_env("pick", noise_scale=-1.0)
    code, lines = one_line_error(capsys, ["expert", "eval", "--task", "pick",
                                          "--noise-scale", "-1"])
    assert code == 2 and len(lines) == 1 and "--noise-scale" in lines[0]


def _rows(rates: dict[tuple[str, str], list[float]]) -> list[dict]:
    return [{"task": t, "model": m, "seed": s, "success_rate": r}
            for (t, m), values in rates.items() for s, r in enumerate(values)]


def test_summary_is_mean_and_population_std_over_seeds():
    summary = summarise(_rows({("pick", "ndp"): [1.0, 0.5, 0.6]}))
    cell = summary["pick"]["ndp"]
    assert cell["n"] == 3
    assert cell["mean"] == pytest.approx(0.7)
    assert cell["std"] == pytest.approx(np.std([1.0, 0.5, 0.6]))


def test_targets_are_decided_only_with_every_task_and_expert():
    tasks = list(PAPER)
    ndp = {t: PAPER[t][1][0] + 0.05 for t in tasks}
    rows = _rows({**{(t, "ndp"): [ndp[t]] for t in tasks},
                  **{(t, "mlp"): [ndp[t] - 0.01] for t in tasks}})
    experts = {t: ndp[t] + 0.05 for t in tasks}
    met = targets(summarise(rows), experts)["met"]
    assert all(v is True for v in met.values())
    partial = targets(summarise(rows), {t: experts[t] for t in tasks[:4]})["met"]
    assert all(v is None for v in partial.values())
    below = dict(experts, throw=ndp["throw"] + 0.5)
    rows_low = [dict(r, success_rate=0.0) if r["task"] == "throw" and r["model"] == "ndp"
                else r for r in rows]
    missed = targets(summarise(rows_low), below)
    assert missed["ndp_ge_paper_ndp"]["throw"] is False
    assert missed["met"]["NDP >= the paper's NDP on every task"] is False
    assert missed["met"]["NDP >= NN on >= 4 of 5"] is True  # 4 of 5 still beat NN


def test_table1_markdown_puts_expert_ours_and_paper_side_by_side():
    rows = _rows({("pick", "mlp"): [0.5, 0.7], ("pick", "ndp"): [0.9, 1.0]})
    text = table1_markdown(rows, {"pick": 1.0}, StudySettings(out=Path(".")), ["mlp", "ndp"])
    line = next(x for x in text.splitlines() if x.startswith("| pick"))
    assert "| 1.00 |" in line
    assert "0.600 +- 0.100 (n=2)" in line and "0.950 +- 0.050 (n=2)" in line
    assert "0.672 +- 0.074" in line and "0.408 +- 0.058" in line


def test_runs_are_named_by_model_and_seed_slow_tasks_first():
    runs = plan_runs(["pick", "push"], ["mlp", "ndp"], [0, 1])
    assert [r.task for r in runs][:4] == ["push"] * 4
    assert {r.name for r in runs} == {"mlp-seed0", "mlp-seed1", "ndp-seed0", "ndp-seed1"}
    sweep = plan_runs(["pick"], ["ndp"], [0], k_values={"pick": [1, 50]})
    assert [(r.name, r.model_config) for r in sweep] == [("ndp-k1-seed0", {"k": 1}),
                                                         ("ndp-k50-seed0", {"k": 50})]


def _mtimes(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*")
            if p.is_file() and p.suffix in (".json", ".safetensors", ".mp4")
            and p.name not in ("results.json",)}


@pytest.mark.slow
def test_report_collects_trains_evaluates_and_resumes_without_redoing(capsys, tmp_path,
                                                                      monkeypatch):
    grid, demos = tmp_path / "grid", tmp_path / "demos"
    argv = ["report", "--grid", str(grid), "--demos", str(demos), "--tasks", "pick",
            "--models", "mlp", "--train-seeds", "0", "1", "--demo-episodes", "3",
            "--epochs", "1", "--episodes", "2", "--videos", "1", "--no-progress"]
    assert main(argv) == 0
    assert (demos / "pick" / "meta" / "info.json").is_file()  # collected when missing
    results = json.loads((grid / "results.json").read_text())
    assert sorted(r["name"] for r in results["runs"]) == ["mlp-seed0", "mlp-seed1"]
    assert {r["eval_seed"] for r in results["runs"]} == {1_000_000}
    assert results["experts"]["pick"] == 1.0
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                          cwd=Path(__file__).parent).stdout.strip()
    assert results["provenance"]["command"] == shlex.join(["ndp-il", *argv])
    assert results["provenance"]["commit"] == head and results["commits"] == [head]
    assert {r["commit"] for r in results["runs"]} == {head}  # each evaluation's own commit
    assert (grid / "pick" / "expert.eval.json").is_file()
    assert (grid / "table1.png").stat().st_size > 0
    assert "(n=2)" in (grid / "table1.md").read_text()
    assert list((grid / "videos" / "pick" / "mlp").glob("episode_1000000.mp4"))
    before = _mtimes(grid)

    (grid / "pick" / "mlp-seed1.eval.json").unlink()  # as if the grid stopped there
    capsys.readouterr()
    assert main(argv) == 0
    after = _mtimes(grid)
    changed = {k for k in before if before[k] != after.get(k)}
    assert changed == {"pick/mlp-seed1.eval.json"}  # nothing else redone

    hard = argv + ["--noise-scale", "2"]
    assert main(hard) == 0
    assert (grid / "pick" / "mlp-seed0.noise2.eval.json").is_file()
    assert json.loads((grid / "pick" / "expert.noise2.eval.json").read_text())[
        "noise_scale"] == 2.0
    assert (grid / "table1_noise2.md").is_file()
    assert {k for k in before if before[k] != _mtimes(grid).get(k)} == changed  # no retrain


    (grid / "pick" / "expert.eval.json").unlink()  # rerun from inside the grid, which holds
    monkeypatch.chdir(grid)  # pick/: not to be taken for the expert's folder
    assert main([*argv[:2], ".", *argv[3:]]) == 0
    assert (grid / "pick" / "expert.eval.json").is_file()


@pytest.mark.slow
def test_a_failed_step_is_counted_once_with_its_reason(capsys, tmp_path):
    from ndp_il.studies.table1 import Grid, Run

    grid, demos = tmp_path / "grid", tmp_path / "demos"
    settings = StudySettings(out=grid, demos=demos, demo_episodes=2, episodes=1, epochs=1,
                             videos=1, jobs=1)
    runs = [Run("pick", "ndp", 0, "ndp-seed0", {"k": 0})]  # training refuses k = 0
    with pytest.raises(NdpError) as caught:
        Grid(settings).run(runs, experts=False, progress=False)
    message = str(caught.value)
    assert message.startswith("1 of 2 study steps failed, 1 skipped after them"), message
    assert "NDPPolicyConfig.k must be an integer >= 1" in message  # the log's last line
    assert capsys.readouterr().err.count("failed:") == 1


def test_report_refusals_are_one_line(capsys, tmp_path):
    code, lines = one_line_error(capsys, ["report", "--grid", str(tmp_path / "g"), "--no-run",
                                          "--tasks", "pick"])
    assert code == 2 and len(lines) == 1 and "no finished runs" in lines[0]
    code, lines = one_line_error(capsys, ["report", "--grid", str(tmp_path / "g"),
                                          "--eval-seed", "5"])
    assert code == 2 and len(lines) == 1 and "demonstration seeds" in lines[0]
    code, lines = one_line_error(capsys, ["report", "--grid", str(tmp_path / "g"),
                                          "--tasks", "juggle"])
    assert code == 2 and len(lines) == 1 and "juggle" in lines[0]


@pytest.mark.slow
def test_a_plan_runs_line_by_line_and_the_report_collects_it(capsys, tmp_path):
    import os
    import subprocess
    import sys

    grid, demos, plan = tmp_path / "grid", tmp_path / "demos", tmp_path / "plan"
    argv = ["report", "--grid", str(grid), "--demos", str(demos), "--tasks", "pick",
            "--models", "mlp", "--train-seeds", "0", "1", "--demo-episodes", "2",
            "--episodes", "1", "--epochs", "1", "--videos", "0"]
    assert main([*argv, "--plan", str(plan)]) == 0
    assert "stage 1 1 lines" in capsys.readouterr().out
    stages = [(plan / f"stage{i}.txt").read_text().splitlines() for i in (1, 2, 3)]
    assert [len(s) for s in stages] == [1, 2, 1]
    assert not (grid / "pick").exists() and not demos.exists()  # nothing was run

    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    for number, lines in enumerate(stages, start=1):  # as the job arrays would, one by one
        for n in range(1, len(lines) + 1):
            done = subprocess.run(["bash", str(plan / "run_line.sh"),
                                   str(plan / f"stage{number}.txt"), str(n)], env=env,
                                  capture_output=True, text=True)
            assert done.returncode == 0, (number, n, done.stdout[-2000:], done.stderr[-2000:])
    results = json.loads((grid / "results.json").read_text())
    assert sorted(r["name"] for r in results["runs"]) == ["mlp-seed0", "mlp-seed1"]
    assert "(n=2)" in (grid / "table1.md").read_text()
    before = _mtimes(grid)
    rerun = subprocess.run(["bash", str(plan / "run_line.sh"), str(plan / "stage2.txt"), "1"],
                           env=env, capture_output=True, text=True)
    assert rerun.returncode == 0 and _mtimes(grid) == before  # a finished line does nothing

    calls = tmp_path / "sbatch.log"  # slurm.sh with a stand-in sbatch that logs its arguments
    fake = tmp_path / "sbatch"
    fake.write_text(f'#!/usr/bin/env bash\necho "$@" >> {calls}\necho 4$(wc -l < {calls})\n')
    fake.chmod(0o755)
    assert subprocess.run(["bash", str(plan / "slurm.sh")], env={**env, "SBATCH": str(fake)},
                          capture_output=True).returncode == 0
    submitted = calls.read_text().splitlines()
    assert submitted[0].startswith("--parsable --array=1-1 ") and "stage1.txt" in submitted[0]
    assert "--array=1-2 --dependency=afterok:41 " in submitted[1]
    assert submitted[2].startswith("--dependency=afterany:42 ") and "stage3.txt 1" in submitted[2]


def test_plan_refusals_are_one_line(capsys, tmp_path):
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "x.txt").write_text("mine")
    base = ["report", "--grid", str(tmp_path / "g"), "--tasks", "pick"]
    code, lines = one_line_error(capsys, [*base, "--plan", str(tmp_path / "p"), "--no-run"])
    assert code == 2 and len(lines) == 1 and "contradicts --no-run" in lines[0]
    code, lines = one_line_error(capsys, [*base, "--plan", str(tmp_path / "taken")])
    assert code == 2 and len(lines) == 1 and "exists: give a new folder" in lines[0]
    assert (tmp_path / "taken" / "x.txt").read_text() == "mine"
    code, lines = one_line_error(capsys, [*base, "--plan", ""])
    assert code == 2 and len(lines) == 1


def test_demonstrations_of_another_kind_are_refused_for_what_they_are(capsys, tmp_path,
                                                                      tiny_digits):
    import shutil

    demos = tmp_path / "demos"
    shutil.copytree(tiny_digits, demos / "pick")
    grid = tmp_path / "g"
    for extra in ([], ["--plan", str(tmp_path / "plan")]):
        code, lines = one_line_error(capsys, ["report", "--grid", str(grid), "--demos",
                                              str(demos), "--tasks", "pick", "--models", "mlp",
                                              "--train-seeds", "0", "--no-progress", *extra])
        assert code == 2 and len(lines) == 1, lines
        assert lines[0].endswith(f"{demos / 'pick'} is a digit-writing dataset, not robot "
                                 f"demonstrations of task pick; use another --demos folder")
    assert not grid.exists() and not (tmp_path / "plan").exists()  # refused before anything
