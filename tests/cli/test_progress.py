"""Progress lines of `marble up` and `marble soak`: they fit the terminal (80 or 40 columns), are redrawn in place
only on a terminal, and a log line written meanwhile does not break them."""

from __future__ import annotations

import argparse
import io
import logging
from types import SimpleNamespace

import pytest

from marble.runtime import logs
from marble.services.supervisor import progress_fields
from marble.tools.soak.run import SoakRun


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def visible(written: str) -> str:
    """What a terminal shows on the last line: after the last carriage return, escape sequences left out."""
    return written.rsplit("\r", 1)[-1].replace(logs.CLEAR_TO_EOL, "").rstrip("\n")


def busy_supervisor() -> SimpleNamespace:
    """A supervisor late in a long, bad run: every figure at its widest."""
    deadline = SimpleNamespace(cycles_missed=123_456, cycles=9_876_543, latency_us=SimpleNamespace(p99=12_345.0))
    monitor = SimpleNamespace(deadline=deadline, state=SimpleNamespace(t_s=98_765.4), max_speed=12.34, max_bound=56.78,
                              min_clearance=1.234, collisions=1234, link_collisions=5678)
    return SimpleNamespace(monitor=monitor, scenario=SimpleNamespace(targets=[None] * 12), target_index=11,
                           mode="safe_stop", targets_reached=11)


def soak_run(faults: bool = True) -> SoakRun:
    return SoakRun(argparse.Namespace(duration=86_400.0, faults=faults))


@pytest.mark.parametrize("columns", [80, 40])
def test_marble_ups_progress_line_fits_the_terminal(columns):
    fields = progress_fields(busy_supervisor())  # type: ignore[arg-type]
    assert fields is not None
    line = logs.fit(fields, columns)
    assert len(line) <= columns - 1, f"{len(line)} characters on a {columns}-column terminal: {line!r}"
    assert line.startswith("t 98765.4s  safe_stop"), f"time and mode come first: {line!r}"


def test_marble_ups_progress_line_shows_every_figure_where_there_is_room():
    fields = progress_fields(busy_supervisor())  # type: ignore[arg-type]
    assert fields is not None
    line = logs.fit(fields, 200)
    for needle in ("target 12/12", "miss 1.25%", "collisions 1234", "clear 1234mm", "link collisions 5678",
                   "p99 12345us", "speed 12.34/56.78m/s", "reached 11"):
        assert needle in line, f"{needle!r} in {line!r}"


def test_marble_ups_progress_waits_for_the_first_state_and_report():
    sup = busy_supervisor()
    sup.monitor.state = None
    assert progress_fields(sup) is None  # type: ignore[arg-type]


@pytest.mark.parametrize("columns", [80, 40])
def test_the_soaks_progress_line_fits_the_terminal(columns):
    run = soak_run()
    line = run.progress_line(43_210.9, columns)
    assert len(line) <= columns - 1, f"{len(line)} characters on a {columns}-column terminal: {line!r}"
    assert line.startswith("soak "), line


def test_the_soaks_progress_line_is_whole_off_a_terminal():
    line = soak_run().progress_line(43_210.9, None)
    assert "[" + "#" * 12 + "-" * 12 + "]" in line and "rss" in line and "faults 0" in line, line


def test_fit_drops_the_least_important_fields_and_cuts_only_a_first_field_too_long():
    assert logs.fit(["aaaa", "bbbb", "cccc"], 12) == "aaaa  bbbb", "a field that does not fit is left out, whole"
    assert logs.fit(["a" * 50, "b"], 20) == "a" * 19, "a first field longer than the line is cut to width - 1"
    assert logs.fit([], 80) == ""


@pytest.mark.parametrize("columns", [80, 40])
def test_on_a_terminal_the_line_is_redrawn_in_place_within_its_width(monkeypatch, columns):
    monkeypatch.setenv("COLUMNS", str(columns))
    term = Terminal()
    status = logs.StatusLine(term)
    status.show(["x" * 30, "y" * 30, "z" * 30])
    status.show(["x" * 30, "y" * 30, "w" * 30])
    written = term.getvalue()
    assert written.count("\r") == 2 and "\n" not in written, "redrawn with \\r, no scrolling"
    assert len(visible(written)) <= columns - 1, visible(written)
    status.close()
    assert term.getvalue().endswith("\n"), "closing leaves the last line and moves to the next"


def test_off_a_terminal_the_line_is_a_plain_line_now_and_then():
    out = io.StringIO()
    status = logs.StatusLine(out, every_s=60.0)
    for _ in range(5):
        status.show(["soak 1%", "miss 0.000%"])
    status.close()
    assert out.getvalue() == "soak 1%  miss 0.000%\n", "one plain line per every_s, no \\r, nothing to close"


def test_off_a_terminal_the_line_can_go_to_the_log_instead():
    lines: list[str] = []
    status = logs.StatusLine(io.StringIO(), every_s=0.0, plain=lines.append)
    status.show(["t 1.0s", "reach"])
    status.show(["t 1.5s", "reach"])
    assert lines == ["t 1.0s  reach", "t 1.5s  reach"]


def test_a_log_line_on_the_terminal_erases_the_progress_line_first_and_redraws_it_after(monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    monkeypatch.delenv("RUST_LOG", raising=False)
    stdout, stderr = Terminal(), Terminal()
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    status = logs.StatusLine(stdout)
    try:
        logs.setup_logging("INFO", json=False, stream=stderr)
        status.show(["t 1.0s", "reach"])
        logging.getLogger("marble.test").warning("axis0 exited")
        assert stdout.getvalue() == ("\rt 1.0s  reach" + logs.CLEAR_TO_EOL + "\r" + logs.CLEAR_TO_EOL
                                     + "\rt 1.0s  reach"), repr(stdout.getvalue())
        assert "WARNING marble.test: axis0 exited\n" in stderr.getvalue()
        status.message("soak: fault: SIGKILL plant")
        assert visible(stdout.getvalue()) == "t 1.0s  reach" and "soak: fault: SIGKILL plant\n" in stdout.getvalue()
    finally:
        status.close()
        for h in root.handlers[:]:
            if h not in handlers:
                root.removeHandler(h)
        root.setLevel(level)
        logging.captureWarnings(False)
