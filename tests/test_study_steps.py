"""What every study grid does with one ndp-il command (ndp_il/studies/study_steps.py)."""

from __future__ import annotations

import shlex

import pytest

from ndp_il.core.errors import NdpError
from ndp_il.studies.study_steps import last_log_line, run_cli, shell_line, write_text


def test_a_failed_step_names_its_exit_status_its_last_log_line_and_its_log(tmp_path):
    log = tmp_path / "steps" / "run.log"
    with pytest.raises(NdpError) as err:
        run_cli(["train", "--model", "bogus", "--dataset", str(tmp_path / "none")], log)
    text = str(err.value)
    assert text.startswith("ndp-il train failed (exit 2: ")
    assert "bogus" in text and text.endswith(f"see {log}")
    assert log.read_text().startswith("$ ndp-il train --model bogus")


def test_the_last_log_line_skips_progress_bars_and_the_command_line(tmp_path):
    log = tmp_path / "x.log"
    log.write_text("$ ndp-il eval\nreal error\nepochs:  50%| 1/2 [00:01<00:01]\r\n")
    assert last_log_line(log) == "real error"
    assert last_log_line(tmp_path / "missing.log") == ""


def test_a_shell_line_quotes_its_arguments_and_appends_to_the_log(tmp_path):
    log = tmp_path / "a b.log"
    line = shell_line(["train", "--model-config", '{"k": 5}'], log)
    words = shlex.split(line)
    assert words[:4] == ["ndp-il", "train", "--model-config", '{"k": 5}']
    assert words[-3:] == [">>", str(log), "2>&1"]


def test_text_is_written_whole_through_a_temporary_file(tmp_path):
    path = tmp_path / "table.md"
    path.write_text("old")
    write_text(path, "new")
    assert path.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]
