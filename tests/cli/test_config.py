"""``marble up --config FILE`` and ``marble config show|check``: the file is decoded and checked before anything
starts, an error names the line, the key and what is allowed, and the command line wins over the file."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import get_args

import msgspec
import pytest

from marble.messages.validate import Envelope
from marble.runtime.config import DEFAULT_ROUTER_ENDPOINT, free_port, not_listening
from marble.scenarios import SCENARIOS
from marble.services.supervisor.cli import config_from_args, dashboard_available
from marble.tools import cli
from marble.tools.config import (
    SETTINGS,
    BusTable,
    ConfigError,
    DashboardTable,
    EnvelopeTable,
    MarbleConfig,
    Scenario,
    decode,
    flatten,
)
from marble.tools.config.command import effective, run_namespace, with_config_file
from marble.tools.config.tomltext import dumps, line_of

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "marble.example.toml"


@pytest.fixture(autouse=True)
def no_marble_environment(monkeypatch):
    for name in [n for n in os.environ if n.startswith("MARBLE_")]:
        monkeypatch.delenv(name)


def parse(*argv: str):  # type: ignore[no-untyped-def]
    """The arguments as ``marble`` takes them (with --config applied)."""
    parser = cli.build_parser()
    return with_config_file(parser, parser.parse_args(argv), list(argv))


def write(tmp_path: Path, text: str, name: str = "marble.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --- where a key is in the text

LINES = """\
# a comment: rate_hz = 1
robot = "arm1"
notes = '''
[envelope]
max_speed_mps = 9
'''
bus.lease_ms = 500

[envelope]  # limits
max_ttl_s = 2.0
  "max_speed_mps" = 1.5
[ dashboard ]
enabled = false
[bus]
tls = { ca = "x" }
"""


@pytest.mark.parametrize("path,line", [
    ("robot", 2),
    ("bus.lease_ms", 7),  # a dotted key at the top level
    ("envelope", 9),
    ("envelope.max_ttl_s", 10),
    ("envelope.max_speed_mps", 11),  # quoted and indented; not the copy inside the multi-line string
    ("dashboard.enabled", 13),
    ("bus.tls.ca", 15),  # inside an inline table: its line
    ("envelope.max_sped", 9),  # not in the text: its table's line
])
def test_line_of_finds_the_line_that_sets_a_dotted_key(path, line):
    assert line_of(LINES, path) == line, f"{path} is set on line {line}"
    assert line_of(LINES, tuple(path.split("."))) == line, "a path may be given as its parts"


def test_line_of_is_none_for_a_key_neither_set_nor_enclosed_in_the_text():
    assert line_of(LINES, "clock") is None
    assert line_of(LINES, "rate_hz") is None, "a key in a comment is not set"


# --- errors: file, line, key, what is allowed

@pytest.mark.parametrize("text,where,allowed", [
    ('robot = "arm1"\n\n[envelope]\nmax_ttl_s = 2\nmax_speed_mps = -1.5\n',
     ":5: envelope.max_speed_mps: Expected `float` > 0.0", "allowed: a finite number > 0"),
    ('clock = "fast"\n', ":1: clock: Invalid enum value 'fast'", 'allowed: one of "lockstep", "realtime"'),
    ('rate_hz = "fast"\n', ":1: rate_hz:", 'allowed: a number > 0 and <= 100000 or "auto"'),
    ("rate_hz = inf\n", ":1: rate_hz:", "<= 100000"),
    ("[bus]\nrouter = 'localhost'\nlease_ms = 50\n", ":2: bus.router:", 'a zenoh endpoint such as "tcp/127.0.0.1:'),
    ("[bus]\nlease_ms = 50\n", ":2: bus.lease_ms: Expected `int` >= 100", "allowed: an integer >= 100"),
    ("[envelope]\neffort_fraction = 1.5\n", ":2: envelope.effort_fraction:", "allowed: a number > 0 and <= 1"),
    ("[envelope]\n\nmax_sped = 1\n", ":3: envelope.max_sped: unknown key", "allowed in [envelope]: max_stiffness_"),
    ("\nspeed = 1\n", ":2: speed: unknown key", "allowed at the top level: robot, scenario, clock, rate_hz"),
    ("[model]\nurdf = 'arm.urdf'\n", ":1: model: Expected `str`, got a table", "allowed: rrp, panda, ur5 or the path"),
    ("bus = 3\n", ":1: bus: Expected a table, got `int`", "allowed: a table with the keys router, lowlatency"),
    ("[dashboard]\nenabled = 'yes'\n", ":2: dashboard.enabled: Expected `bool`", "allowed: true or false"),
    ("duration_s = 0\n", ":1: duration_s:", "> 0 (or leave the key out)"),
    ('robot = "arm/1"\n', ":1: robot:", 'letters, digits, "_" or "-"'),
])
def test_a_bad_value_is_named_by_file_line_and_key_with_what_is_allowed(text, where, allowed):
    with pytest.raises(ConfigError) as err:
        decode(text, "marble.toml")
    assert str(err.value).startswith("marble.toml" + where), str(err.value)
    assert allowed in str(err.value), str(err.value)


@pytest.mark.parametrize("text,line", [("robot = 'arm1'\nrate_hz = = 5\n", 2), ("[bus\nlease_ms = 5\n", 1),
                                       ("robot = 'arm1'\nx = [\n", 2)])
def test_invalid_toml_is_named_by_its_line(text, line):
    with pytest.raises(ConfigError, match=rf"^marble\.toml:{line}: not valid TOML: "):
        decode(text, "marble.toml")


def test_marble_up_with_a_bad_file_exits_2_with_the_message_and_starts_nothing(tmp_path):
    router = f"tcp/127.0.0.1:{free_port()}"
    logs = tmp_path / "logs"
    bad = write(tmp_path, f'log_dir = "{logs}"\nclock = "lockstep"\n[bus]\nrouter = "{router}"\n'
                          "[envelope]\nmax_speed_mps = -1\n", "bad.toml")
    proc = subprocess.run([sys.executable, "-m", "marble", "up", "--config", str(bad), "--duration", "2",
                           "--no-dashboard", "--log-dir", str(logs), "--router", router],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc
    assert f"marble up: error: {bad}:6: envelope.max_speed_mps: Expected `float` > 0.0" in proc.stderr, proc.stderr
    assert not logs.exists(), "no log dir is made"
    assert not_listening(router) is not None, f"nothing listens at {router}"
    assert "ready" not in proc.stdout, "nothing is started"


def test_a_missing_file_exits_2_naming_it(tmp_path, capsys):
    assert cli.main(["up", "--config", str(tmp_path / "none.toml")]) == 2
    assert f"{tmp_path / 'none.toml'}: cannot read it (No such file or directory)" in capsys.readouterr().err


# --- precedence: command line > file > environment > defaults

def test_an_option_on_the_command_line_wins_over_the_file_and_the_file_over_the_default(tmp_path):
    f = write(tmp_path, "rate_hz = 500\n")
    assert config_from_args(parse("up", "--config", str(f), "--rate", "250"), embedded=True).rate_hz == 250.0, \
        "--rate 250 wins over the file's 500"
    assert config_from_args(parse("up", "--config", str(f)), embedded=True).rate_hz == 500.0, "the file's 500"
    assert config_from_args(parse("up"), embedded=True).rate_hz == 1000.0, "no file, no option: the default"
    assert parse("up", "--config", str(write(tmp_path, "rate_hz = 'auto'\n"))).rate == "auto"


def test_a_command_line_option_equal_to_the_default_still_wins_over_the_file(tmp_path):
    f = write(tmp_path, "rate_hz = 500\n[bus]\nlease_ms = 500\n")
    args = parse("up", "--config", str(f), "--rate", "1000", "--lease-ms", "1000")
    assert (args.rate, args.lease_ms) == (1000.0, 1000)


def test_envelope_limits_from_the_file_and_the_command_line_merge_limit_by_limit(tmp_path):
    f = write(tmp_path, "[envelope]\nmax_speed_mps = 1.5\nmax_ttl_s = 2\n")
    run = config_from_args(parse("up", "--config", str(f), "--envelope", "max_speed_mps=1.0",
                                 "--envelope", "max_interface_force_n=80"), embedded=True)
    assert run.envelope == Envelope(max_speed_mps=1.0, max_ttl_s=2.0, max_interface_force_n=80.0)


def test_the_file_wins_over_the_environment_and_a_key_left_out_keeps_it(tmp_path, monkeypatch):
    monkeypatch.setenv("MARBLE_ROBOT", "arm7")
    monkeypatch.setenv("MARBLE_LOWLATENCY", "1")
    f = write(tmp_path, 'robot = "arm3"\n')
    run = config_from_args(parse("up", "--config", str(f)), embedded=True)
    assert run.common.robot == "arm3" and run.common.bus.lowlatency, (run.common.robot, run.common.bus.lowlatency)


def test_every_key_of_the_file_reaches_the_run(tmp_path):
    f = write(tmp_path, f"""robot = "arm2"\nscenario = "free"\nclock = "lockstep"\nrate_hz = 250\nduration_s = 3
log_dir = "{tmp_path / 'logs'}"\nreport = "{tmp_path / 'r.json'}"\n[envelope]\nmax_ttl_s = 2
[bus]\nrouter = "tcp/127.0.0.1:7500"\nlowlatency = true\nlease_ms = 500\n[dashboard]\nenabled = false\n""")
    run = config_from_args(parse("up", "--config", str(f)), embedded=True)
    assert (run.common.robot, run.scenario, run.clock, run.rate_hz, run.duration_s) == \
        ("arm2", "free", "lockstep", 250.0, 3.0)
    assert (run.log_dir, run.report_path) == (tmp_path / "logs", tmp_path / "r.json")
    assert run.envelope == Envelope(max_ttl_s=2.0)
    assert (run.router_endpoint, run.common.bus.connect) == ("tcp/127.0.0.1:7500", ("tcp/127.0.0.1:7500",))
    assert (run.common.bus.lowlatency, run.common.bus.lease_ms, run.dashboard) == (True, 500, False)


def test_a_dashboard_turned_off_in_the_file_is_turned_on_by_dashboard(tmp_path):
    f = write(tmp_path, "[dashboard]\nenabled = false\n")
    assert parse("up", "--config", str(f)).no_dashboard
    assert not parse("up", "--config", str(f), "--dashboard").no_dashboard


# --- marble config show / check

def test_config_show_prints_what_marble_up_runs_with_and_where_each_value_came_from(tmp_path, capsys):
    f = write(tmp_path, "rate_hz = 500\nclock = 'lockstep'\n[envelope]\nmax_ttl_s = 2\n")
    argv = ["config", "show", "--config", str(f), "--rate", "250", "--envelope", "max_speed_mps=1.5", "--no-dashboard"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    shown, _ = decode(out)
    assert shown == effective(config_from_args(run_namespace(parse(*argv)), embedded=True), 250.0), out
    assert (shown.rate_hz, shown.clock, shown.envelope.max_ttl_s, shown.envelope.max_speed_mps) == \
        (250.0, "lockstep", 2.0, 1.5)
    for line in ("rate_hz = 250.0  # --rate", f'clock = "lockstep"  # {f}', f"max_ttl_s = 2.0  # {f}",
                 "max_speed_mps = 1.5  # --envelope", 'robot = "arm1"  # default',
                 "# duration_s: not set (default)", "enabled = false  # --no-dashboard"):
        assert line in out.splitlines(), f"{line!r} in\n{out}"


def test_config_show_json_is_the_same_configuration(capsys):
    assert cli.main(["config", "show", "--json", "--rate", "auto", "--no-dashboard"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["rate_hz"] == "auto" and data["duration_s"] is None
    assert data["bus"]["router"] == DEFAULT_ROUTER_ENDPOINT, "the endpoint marble up would use"
    assert msgspec.convert(data, MarbleConfig) == MarbleConfig(
        rate_hz="auto", bus=BusTable(router=DEFAULT_ROUTER_ENDPOINT), dashboard=DashboardTable(enabled=False),
        log_dir="out/logs")


def test_each_robot_gets_its_own_log_folder_by_default(capsys):
    """Two robots side by side wrote their services' logs into one folder; the default robot keeps out/logs."""
    assert cli.main(["config", "show", "--json", "--robot", "right", "--no-dashboard"]) == 0
    assert json.loads(capsys.readouterr().out)["log_dir"] == "out/logs-right"
    assert cli.main(["config", "show", "--json", "--robot", "right", "--log-dir", "/tmp/x", "--no-dashboard"]) == 0
    assert json.loads(capsys.readouterr().out)["log_dir"] == "/tmp/x", "an explicit folder wins"


def test_config_check_says_ok_for_a_good_file_and_exits_2_naming_the_line_of_a_bad_one(tmp_path, capsys):
    assert cli.main(["config", "check", str(write(tmp_path, "rate_hz = 500\n"))]) == 0
    assert "ok (1 key set" in capsys.readouterr().out
    bad = write(tmp_path, "rate_hz = 500\n[bus]\nlease_ms = 5\n", "bad.toml")
    assert cli.main(["config", "check", str(bad)]) == 2
    assert f"marble config: error: {bad}:3: bus.lease_ms: " in capsys.readouterr().err


def test_config_check_refuses_what_marble_up_would_refuse_past_the_schema(tmp_path, capsys):
    f = write(tmp_path, f'[bus]\ntls_dir = "{tmp_path}"\n')
    assert cli.main(["config", "check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "marble up would refuse it: --tls-dir" in err and "missing" in err, err


# --- the schema, the options and the example stay together

def test_the_example_sets_every_key_to_its_default():
    config, _ = decode(EXAMPLE.read_text(), EXAMPLE.name)
    assert config == MarbleConfig(), "marble.example.toml: an active key differs from the schema's default"


def test_every_key_of_the_schema_is_in_the_example_with_a_valid_value():
    text = EXAMPLE.read_text()
    uncommented = re.sub(r"(?m)^# ([a-z_]+ = )", r"\1", text)  # the optional keys, set to their sample values
    _, keys = decode(uncommented, EXAMPLE.name)
    every = set(flatten(msgspec.to_builtins(MarbleConfig())))
    assert set(keys) == every, f"missing from marble.example.toml: {sorted(every - keys)}; unknown: {keys - every}"


def test_the_example_changes_nothing_marble_up_would_do_without_it():
    with_file = config_from_args(parse("up", "--config", str(EXAMPLE)), embedded=True)
    assert with_file == config_from_args(parse("up"), embedded=True)


def test_the_schemas_defaults_are_marble_ups():
    default = effective(config_from_args(parse("up"), embedded=True), 1000.0)
    assert default == MarbleConfig(bus=BusTable(router=DEFAULT_ROUTER_ENDPOINT),
                                   dashboard=DashboardTable(enabled=dashboard_available()),
                                   log_dir="out/logs")  # the file's default (unset): the default robot's folder


def test_every_key_stands_for_an_option_of_marble_up():
    parser = cli.build_parser()
    up = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["up"]
    options = {o: a.dest for a in up._actions for o in a.option_strings}
    assert {s.flag: s.dest for s in SETTINGS}.items() <= options.items()
    leaves = set(flatten(msgspec.to_builtins(MarbleConfig())))
    assert {s.key for s in SETTINGS} | {f"envelope.{f.name}" for f in dataclasses.fields(Envelope)} == leaves


def test_the_envelope_table_is_the_envelope():
    assert [(f.name, f.default) for f in dataclasses.fields(Envelope)] == \
        [(f.name, f.default) for f in msgspec.structs.fields(EnvelopeTable)]


def test_the_scenarios_are_marble_ups():
    assert set(get_args(Scenario)) == set(SCENARIOS)


def test_dumps_writes_toml_that_reads_back():
    table = {"a": 1, "b": 'say "hi"\n', "c": None, "t": {"x": 1.5e-5, "y": True, "odd key": "v"}}
    text = dumps(table, {"a": "note"})
    assert "a = 1  # note" in text and "# c: not set" in text
    assert tomllib.loads(text) == {"a": 1, "b": 'say "hi"\n', "t": {"x": 1.5e-5, "y": True, "odd key": "v"}}
