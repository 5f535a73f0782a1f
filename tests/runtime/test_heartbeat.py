"""The health file a container's healthcheck reads (marble.runtime.heartbeat, deploy/healthcheck.sh): each service's
own verdict, refreshed with every health message; the check is a shell reading it, and it ends a process that
stopped running so that the restart policy brings the service back."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from testkit import eventually

from marble.runtime import heartbeat
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.plant.service import STUCK_S, PlantConfig, PlantLoop

ROOT = Path(__file__).resolve().parents[2]
CHECK = str(ROOT / "deploy" / "healthcheck.sh")

BEATING = """
import sys, time
from marble.runtime.heartbeat import Heartbeat
hb = Heartbeat(sys.argv[1])
while True:
    hb.beat(True, "ok: beating")
    time.sleep(0.1)
"""


def check(path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["sh", CHECK, *args], env={**os.environ, "MARBLE_HEALTH_FILE": str(path)},
                          capture_output=True, text=True, timeout=10)


def test_a_service_shell_writes_its_verdict_with_every_health_message(tmp_path: Path) -> None:
    path = tmp_path / "health"
    shell = ServiceShell(CommonConfig(health_file=str(path)), "axis0", MemoryNetwork().bus())
    shell.publish_health("ok", "command 3 in force")
    assert heartbeat.read(str(path)) == (True, os.getpid(), "ok: command 3 in force")
    shell.publish_health("degraded", "not stepping")
    assert heartbeat.read(str(path))[0] is False
    assert path.read_text().startswith("stuck ")


def test_no_health_file_is_written_unless_one_is_asked_for(tmp_path: Path) -> None:
    shell = ServiceShell(CommonConfig(), "axis0", MemoryNetwork().bus())
    shell.publish_health("ok", "x")
    assert shell.heartbeat is None and list(tmp_path.iterdir()) == []


def test_an_unwritable_health_file_is_said_once_and_the_service_goes_on(tmp_path: Path, caplog) -> None:
    shell = ServiceShell(CommonConfig(health_file=str(tmp_path / "no" / "such" / "dir" / "health")), "plant",
                         MemoryNetwork().bus())
    for _ in range(3):
        shell.publish_health("ok", "x")
    said = [r for r in caplog.records if "cannot write the health file" in r.getMessage()]
    assert len(said) == 1, [r.getMessage() for r in caplog.records]


def test_the_check_passes_a_fresh_ok_and_fails_a_missing_a_stuck_or_a_stale_file(tmp_path: Path) -> None:
    path = tmp_path / "health"
    r = check(path)
    assert r.returncode == 1 and "starting" in r.stdout
    heartbeat.Heartbeat(str(path)).beat(True, "ok: in force")
    r = check(path)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stdout
    heartbeat.Heartbeat(str(path)).beat(False, "degraded: not stepping")
    r = check(path, "2", "99")
    assert r.returncode == 1 and "does not do its job: degraded: not stepping" in r.stdout, r.stdout
    heartbeat.Heartbeat(str(path)).beat(True, "ok")
    old = time.time() - 10
    os.utime(path, (old, old))
    r = check(path, "2", "99")
    assert r.returncode == 1 and "hung or stopped" in r.stdout, r.stdout


def test_a_stopped_process_is_ended_by_the_second_stale_check_and_a_running_one_never(tmp_path: Path) -> None:
    path = tmp_path / "health"
    proc = subprocess.Popen([sys.executable, "-c", BEATING, str(path)], cwd=ROOT)
    try:
        assert eventually(path.exists, 10.0)
        for _ in range(3):  # running: every check passes, nothing is ended
            assert check(path, "2").returncode == 0
            time.sleep(0.3)
        assert proc.poll() is None
        proc.send_signal(signal.SIGSTOP)
        time.sleep(3.2)  # > MAX_AGE_S (2 s; the file's mtime counts in whole seconds)
        first = check(path, "2")
        assert first.returncode == 1 and "check 1 in a row" in first.stdout and proc.poll() is None, first.stdout
        second = check(path, "2")
        assert second.returncode == 1 and f"ending process {proc.pid}" in second.stdout, second.stdout
        assert proc.wait(5) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_process_resumed_before_the_second_check_is_not_ended(tmp_path: Path) -> None:
    """docker pause / unpause, or SIGSTOP then SIGCONT: one stale check, then the file is fresh again."""
    path = tmp_path / "health"
    proc = subprocess.Popen([sys.executable, "-c", BEATING, str(path)], cwd=ROOT)
    try:
        assert eventually(path.exists, 10.0)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(3.2)
        assert check(path, "2").returncode == 1
        proc.send_signal(signal.SIGCONT)
        assert eventually(lambda: check(path, "2").returncode == 0, 3.0)
        assert proc.poll() is None
    finally:
        proc.kill()
        proc.wait()


@pytest.mark.parametrize(("clock", "degraded"), [("realtime", True), ("lockstep", False)])
def test_a_plant_whose_clock_stands_still_says_it_is_degraded_in_real_time_only(clock: str, degraded: bool,
                                                                              monkeypatch) -> None:
    """In lockstep the plant waits for the axes (not its own fault); in real time it must step regardless."""
    shell = ServiceShell(CommonConfig(), "plant", MemoryNetwork().bus())
    loop = PlantLoop(PlantConfig(clock=clock), shell)
    loop.phase = "running"
    now = [1000.0]
    monkeypatch.setattr("marble.services.plant.service.time.monotonic", lambda: now[0])
    assert loop.status()[0] == "ok"
    now[0] += STUCK_S / 2
    assert loop.status()[0] == "ok"
    now[0] += STUCK_S
    status, detail, _ = loop.status()
    assert (status == "degraded") == degraded, detail
    if degraded:
        assert "not stepping: still at cycle 0" in detail
    loop.monitor.cycles += 1  # a step: ok at once
    assert loop.status()[0] == "ok"


def test_the_router_refreshes_its_health_file_while_it_runs(tmp_path: Path) -> None:
    import threading

    from marble.runtime import BusConfig
    from marble.runtime.config import free_port
    from marble.services.router import main

    path = tmp_path / "health"
    stop = threading.Event()
    router = threading.Thread(target=main, args=(BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",)), stop,
                                                 str(path)))
    router.start()
    try:
        assert eventually(path.exists, 10.0)
        working, pid, detail = heartbeat.read(str(path))
        assert working and pid == os.getpid() and detail.startswith("routing on tcp/127.0.0.1:")
    finally:
        stop.set()
        router.join(10)
