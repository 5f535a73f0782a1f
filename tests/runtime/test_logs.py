"""Logs: levels and formats, one line per event, JSON lines, zenoh's own log through Python logging, and no print on
the service paths."""

from __future__ import annotations

import argparse
import ast
import io
import json
import logging
import re
import signal
import socket
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from marble.runtime import logs

ROOT = Path(__file__).resolve().parents[2]
ISO = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z"
SERVICE_PATHS = (ROOT / "marble" / "services", ROOT / "marble" / "runtime")


@pytest.fixture
def root_logging():
    """setup_logging configures the root logger of this (the test) process: put it back afterwards."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    for h in root.handlers[:]:
        if h not in handlers:
            root.removeHandler(h)
            h.close()
    root.setLevel(level)
    logging.captureWarnings(False)


@pytest.mark.parametrize("text,name", [("debug", "DEBUG"), ("INFO", "INFO"), (" Warning ", "WARNING"),
                                       ("warn", "WARNING"), ("error", "ERROR"), ("critical", "CRITICAL")])
def test_a_level_is_read_in_any_case_and_the_rust_spelling_of_warn_is_accepted(text, name):
    assert logs.parse_level(text) == name


@pytest.mark.parametrize("bad", ["loud", "", "10", "inf"])
def test_a_bad_level_is_a_value_error_naming_every_allowed_level(bad):
    with pytest.raises(ValueError) as err:
        logs.parse_level(bad)
    assert all(level in str(err.value) for level in logs.LEVELS), f"the message names the allowed levels: {err.value}"
    assert repr(bad) in str(err.value), "and the value that was refused"


def test_the_format_is_text_or_json_and_anything_else_names_both():
    assert logs.parse_format("json") is True and logs.parse_format("TEXT") is False
    with pytest.raises(ValueError, match="text, json"):
        logs.parse_format("yaml")


def test_the_options_take_their_defaults_from_the_environment_and_refuse_a_bad_one(monkeypatch, capsys):
    def parse(*argv: str) -> argparse.Namespace:
        parser = argparse.ArgumentParser(prog="svc")
        logs.add_log_arguments(parser)
        return parser.parse_args(list(argv))

    monkeypatch.delenv("MARBLE_LOG", raising=False)
    monkeypatch.delenv("MARBLE_LOG_FORMAT", raising=False)
    assert (parse().log_level, parse().log_format) == ("INFO", "text"), "INFO and text without any setting"
    monkeypatch.setenv("MARBLE_LOG", "debug")
    monkeypatch.setenv("MARBLE_LOG_FORMAT", "json")
    assert (parse().log_level, parse().log_format) == ("DEBUG", "json"), "the environment sets the defaults"
    assert parse("--log-level", "error").log_level == "ERROR", "the option wins over the environment"
    monkeypatch.setenv("MARBLE_LOG", "loud")
    with pytest.raises(SystemExit) as ex:
        parse()
    assert ex.value.code == 2
    err = capsys.readouterr().err
    assert "--log-level" in err and "MARBLE_LOG" in err and "DEBUG, INFO, WARNING" in err, err


def test_text_lines_carry_an_iso_time_the_level_and_the_logger_and_fold_an_exception_into_one_line(root_logging):
    out = io.StringIO()
    logs.setup_logging("DEBUG", json=False, stream=out)
    log = logging.getLogger("marble.test")
    log.debug("one %s", "event")
    try:
        raise RuntimeError("broken\nacross lines")
    except RuntimeError:
        log.exception("it failed")
    lines = out.getvalue().splitlines()
    assert len(lines) == 2, f"one line per event, the traceback included: {lines}"
    assert re.fullmatch(ISO + r" DEBUG marble\.test: one event", lines[0]), lines[0]
    assert re.match(ISO + r" ERROR marble\.test: it failed Traceback", lines[1]), lines[1]
    assert "RuntimeError: broken\\nacross lines" in lines[1], "newlines are written \\n, so the line can be unfolded"


def test_json_lines_parse_as_json_with_time_level_logger_message_and_exception(root_logging):
    out = io.StringIO()
    logs.setup_logging("INFO", json=True, stream=out)
    log = logging.getLogger("marble.test")
    log.debug("below the level")
    log.info("ready in %d ms", 12)
    try:
        1 / 0  # noqa: B018
    except ZeroDivisionError:
        log.error("step failed", exc_info=True)
    records = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [r["msg"] for r in records] == ["ready in 12 ms", "step failed"], "DEBUG is filtered out at INFO"
    first, second = records
    assert set(first) == {"ts", "level", "logger", "msg"} and first["level"] == "INFO"
    assert first["logger"] == "marble.test" and re.fullmatch(ISO, first["ts"]), first
    assert second["level"] == "ERROR" and "ZeroDivisionError" in second["exc"], second


def test_the_level_and_format_come_from_the_environment_when_not_given(root_logging, monkeypatch):
    monkeypatch.setenv("MARBLE_LOG", "warning")
    monkeypatch.setenv("MARBLE_LOG_FORMAT", "json")
    monkeypatch.delenv("RUST_LOG", raising=False)
    out = io.StringIO()
    settings = logs.setup_logging(stream=out)
    assert settings == ("WARNING", True)
    assert settings.environ() == {"MARBLE_LOG": "WARNING", "MARBLE_LOG_FORMAT": "json"}, "what children inherit"
    logging.getLogger("marble.test").info("hidden")
    logging.getLogger("marble.test").warning("shown")
    assert [json.loads(line)["msg"] for line in out.getvalue().splitlines()] == ["shown"]
    monkeypatch.setenv("MARBLE_LOG", "chatty")
    with pytest.raises(ValueError, match="DEBUG, INFO, WARNING, ERROR, CRITICAL"):
        logs.setup_logging(stream=out)


def test_setting_up_twice_replaces_the_handler_instead_of_doubling_every_line(root_logging):
    first, second = io.StringIO(), io.StringIO()
    logs.setup_logging("INFO", json=False, stream=first)
    logs.setup_logging("INFO", json=False, stream=second)
    logging.getLogger("marble.test").info("once")
    assert first.getvalue() == "" and second.getvalue().count("once") == 1


def test_python_warnings_become_log_records(root_logging):
    out = io.StringIO()
    logs.setup_logging("INFO", json=True, stream=out)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.warn("an old option", UserWarning, stacklevel=1)
    (record,) = [json.loads(line) for line in out.getvalue().splitlines()]
    assert record["logger"] == "py.warnings" and "an old option" in record["msg"], record


# --- zenoh's own log -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("line,expected", [
    ("2026-12-17T12:29:54.312124Z  INFO ThreadId(01) zenoh::net::runtime: Using ZID: 2c1b",
     (logging.INFO, "zenoh.net.runtime", "Using ZID: 2c1b")),
    ("\x1b[2m2026-12-17T12:29:54Z\x1b[0m \x1b[33m WARN\x1b[0m ThreadId(07) rx-1 zenoh_transport::unicast: "
     "Error: link closed: retrying", (logging.WARNING, "zenoh_transport.unicast", "Error: link closed: retrying")),
    ("2026-12-17T12:29:54Z ERROR ThreadId(03) quinn::endpoint: drop", (logging.ERROR, "zenoh.dependency.quinn.endpoint",
                                                                       "drop")),
    ("exudyn says hello\n", (logging.INFO, "marble.stdout", "exudyn says hello")),
])
def test_a_line_of_zenohs_log_becomes_a_record_of_its_module(line, expected):
    from marble.runtime.zenoh_bus import zenoh_log_record

    assert zenoh_log_record(line) == expected


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_router(env: dict[str, str], port: int, timeout_s: float) -> subprocess.CompletedProcess[str]:
    """The router, a service module, in a process of its own: stopped with SIGTERM once it says it is ready."""
    proc = subprocess.Popen([sys.executable, "-u", "-m", "marble.services.router", "--listen", f"tcp/127.0.0.1:{port}"],
                            cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    first = proc.stdout.readline()
    if first:
        proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, first + out, err)


def clean_env(**more: str) -> dict[str, str]:
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith(("MARBLE_LOG", "RUST_LOG"))}
    return {**env, **more}


def test_a_service_logs_timestamped_lines_on_stderr_and_keeps_stdout_for_its_ready_line():
    with socket.socket() as taken:  # the router cannot listen there: it says so in a log line and exits 2
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        r = run_router(clean_env(MARBLE_LOG="DEBUG"), taken.getsockname()[1], 30.0)
    assert r.returncode == 2, f"exit {r.returncode}: {r.stdout} {r.stderr}"
    assert r.stdout == "", f"nothing but the ready line goes to stdout: {r.stdout!r}"
    lines = r.stderr.splitlines()
    assert any(re.match(ISO + r" ERROR marble\.services\.router: cannot listen on tcp/127\.0\.0\.1:\d+: the port is "
                        r"taken", ln) for ln in lines), lines
    assert all(re.match(ISO + r" [A-Z]+ \S+: ", ln) for ln in lines), f"every line is a timestamped event: {lines}"


def test_with_rust_log_zenohs_own_log_comes_through_python_logging_as_json(tmp_path):
    r = run_router(clean_env(RUST_LOG="zenoh=info", MARBLE_LOG_FORMAT="json"), free_port(), 30.0)
    assert r.returncode == 0, f"exit {r.returncode}: {r.stdout} {r.stderr}"
    assert r.stdout.splitlines() == [r.stdout.splitlines()[0]] and r.stdout.startswith("router ready on tcp/"), \
        f"stdout still carries the ready line, and only it: {r.stdout!r}"
    records = [json.loads(line) for line in r.stderr.splitlines()]
    zenoh = [rec for rec in records if rec["logger"].startswith("zenoh.")]
    assert zenoh, f"zenoh's own lines (RUST_LOG=zenoh=info) came through logging: {r.stderr}"
    assert all(rec["level"] in ("INFO", "WARNING", "ERROR") for rec in zenoh), "RUST_LOG filters them: no DEBUG"
    assert any("Zenoh can be reached at" in rec["msg"] for rec in zenoh), zenoh


# --- nothing on the service paths prints ---------------------------------------------------------------------------

def test_no_service_and_no_runtime_module_prints():
    found = []
    for path in sorted(p for top in SERVICE_PATHS for p in top.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if name in ("print", "print_exc", "print_exception", "pprint"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno} {name}(")
    assert not found, "log through logging (marble.runtime.logs) instead of printing:\n" + "\n".join(found)
