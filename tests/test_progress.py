"""Progress bars: tqdm's bar on a terminal; whole lines, few of them, in a file or a CI log."""

import io
import re
from pathlib import Path

import pytest

from ndp_il.core import progress
from ndp_il.core.progress import LineBar, progress_bar

PACKAGE = Path(__file__).resolve().parents[1] / "ndp_il"


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


class Clock:
    """A stand-in for the module's ``monotonic``: it moves only when told."""

    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def lines_of(stream: io.StringIO) -> list[str]:
    text = stream.getvalue()
    assert "\r" not in text and "\x1b" not in text, repr(text)
    assert text.endswith("\n"), repr(text)
    return text.splitlines()


def test_many_fast_updates_in_a_file_are_two_whole_lines():
    stream = io.StringIO()
    with progress_bar(total=10_000, initial=40, desc="collect throw", unit="episode",
                      file=stream) as bar:
        assert isinstance(bar, LineBar)
        for i in range(9_960):
            bar.update(1)
            bar.set_postfix(success=f"{i / 10_000:.2f}")
    lines = lines_of(stream)
    assert len(lines) == 2, lines  # the start and the end
    assert lines[0].startswith("collect throw:   0%| 40/10000 ")
    assert lines[-1].startswith("collect throw: 100%| 10000/10000 [")
    assert "episode/s, success=1.00]" in lines[-1]
    assert all("%|" in line for line in lines)  # how log readers skip a bar's lines


def test_a_line_at_most_every_interval(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(progress, "monotonic", clock)
    stream = io.StringIO()
    bar = progress_bar(total=100, desc="train nn", unit="batch", file=stream, mininterval=0)
    for _ in range(100):
        clock.now += 1.0  # one second per batch: a line every 10 batches
        bar.update(1)
    clock.now += 0.5
    bar.close()
    bar.close()  # a second close writes nothing
    lines = lines_of(stream)
    counts = [int(re.search(r"\| (\d+)/100 ", line).group(1)) for line in lines]
    assert counts == [0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100], lines


def test_the_last_line_is_written_once(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(progress, "monotonic", clock)
    stream = io.StringIO()
    bar = progress_bar(total=3, desc="eval", unit="ep", file=stream, mininterval=0)
    clock.now += 11
    bar.update(3)  # a periodic line that already shows the final count
    bar.close()
    assert [line.split("|")[1].split()[0] for line in lines_of(stream)] == ["0/3", "3/3"]


def test_a_redraw_without_news_is_no_line(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(progress, "monotonic", clock)
    stream = io.StringIO()
    bar = progress_bar(total=3, desc="synthesising digits", file=stream, mininterval=0)
    clock.now += 11
    bar.refresh()  # as tqdm's monitor thread does for a bar whose count has not moved
    bar.update(1)
    clock.now += 11
    bar.refresh()
    clock.now += 11
    bar.refresh()
    bar.set_postfix(loss="0.5")  # news
    lines = lines_of(stream)
    assert [line.split("|")[1].split()[0] for line in lines] == ["0/3", "1/3", "1/3"], lines
    assert lines[-1].endswith(", loss=0.5]")


def test_iterating_and_an_unknown_total():
    stream = io.StringIO()
    assert list(progress_bar(range(500), desc="tracing", unit="chunk", file=stream)) == [
        *range(500)]
    assert lines_of(stream)[-1].startswith("tracing: 100%| 500/500 [")

    stream = io.StringIO()
    bar = progress_bar(desc="rollouts", unit="ep", file=stream, leave=False)
    bar.update(7)
    bar.close()
    last = lines_of(stream)[-1]
    assert last.startswith("rollouts: 7ep [") and "%|" not in last


def test_a_disabled_bar_writes_nothing():
    stream = io.StringIO()
    with progress_bar(total=5, desc="synthesising digits", file=stream, disable=True) as bar:
        bar.update(5)
    assert stream.getvalue() == ""


def test_on_a_terminal_it_is_tqdms_bar():
    stream = FakeTerminal()
    with progress_bar(total=50, desc="collect pick", unit="episode", file=stream,
                      mininterval=0) as bar:
        assert not isinstance(bar, LineBar)
        for _ in range(50):
            bar.update(1)
    text = stream.getvalue()
    assert text.count("\r") > 10  # redrawn in place
    assert "collect pick: 100%|" in text and "50/50" in text


@pytest.mark.parametrize("stream", [io.StringIO(), object()])
def test_a_stream_without_a_terminal_is_not_one(stream):
    assert not progress.is_terminal(stream)


def test_every_bar_of_the_package_comes_from_progress_bar():
    calls = re.compile(r"\btqdm\s*\(")
    found = [str(path.relative_to(PACKAGE)) for path in sorted(PACKAGE.rglob("*.py"))
             if path.name != "progress.py" and calls.search(path.read_text())]
    assert found == [], "make the bar with ndp_il.core.progress.progress_bar"


def test_the_package_sets_a_postfix_before_the_update_that_writes_the_line():
    """A log line shows the postfix of its own count: callers set it first, then update."""
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        late = re.findall(r"bar\.update\(1\)\n\s*bar\.set_postfix\(", text)
        assert not late, f"{path}: set_postfix after update shows the previous step's postfix"


def test_a_postfix_set_without_refresh_reaches_the_next_line(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(progress, "monotonic", clock)
    stream = io.StringIO()
    bar = LineBar(total=3, desc="study", unit="step", file=stream)
    clock.now += 11
    bar.set_postfix(elapsed="11s", refresh=False)
    bar.update(1)
    bar.close()
    assert lines_of(stream)[1].startswith("study:  33%| 1/3") and "elapsed=11s" in \
        lines_of(stream)[1]
