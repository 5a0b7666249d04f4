"""Progress: a bar on a terminal, a few lines in a log, nothing when quiet."""
from __future__ import annotations

import io

import pytest

from symform.progress import Progress, stage_printer


def test_a_log_gets_one_line_per_stage_and_a_count_every_tenth():
    out = io.StringIO()
    with Progress(100, "sweep", stream=out) as bar:
        bar.stage("100 runs to run")
        for k in range(100):
            bar.update(failed=(k == 7))
    lines = out.getvalue().splitlines()
    assert lines[0] == "sweep: 100 runs to run"
    counts = lines[1:]
    assert len(counts) == 11                       # runs 1, 10, 20, ..., 100: a log stays short
    assert counts[-1] == "sweep: 100/100 done, 1 failed"


def test_quiet_prints_nothing():
    out = io.StringIO()
    with Progress(3, "sweep", quiet=True, stream=out) as bar:
        bar.stage("x")
        bar.update()
    stage_printer(quiet=True)("nothing")
    assert out.getvalue() == ""


def test_a_terminal_gets_a_tqdm_bar():
    pytest.importorskip("tqdm")

    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    with Progress(None, "sweep", stream=out) as bar:
        bar.total = 4                                # known later, as in a sweep
        for _ in range(4):
            bar.update()
    assert "4/4" in out.getvalue() and "|" in out.getvalue()     # tqdm's bar, not our log lines
    assert "done" not in out.getvalue()
