"""Several robots on one zenoh network: one router, each robot a ``marble up --no-router`` on it.

The robots run in lockstep: what is tested is the network (each robot its own loop, one router for all), and
lockstep holds on any machine. Whether two 1 kHz robots fit in real time on a given machine is a benchmark's
question (``benchmarks/robots.py``): on a slow day two robots in real time missed 25-45 % each here."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from marble.messages import keys
from marble.runtime import BusConfig, open_bus
from marble.runtime.config import free_port

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
MARBLE = [sys.executable, "-m", "marble"]


def up_argv(robot: str, router: str, tmp: Path, *more: str) -> list[str]:
    return [*MARBLE, "up", "--quiet", "--no-dashboard", "--no-router", "--router", router, "--robot", robot,
            "--report", str(tmp / f"{robot}.json"), "--log-dir", str(tmp / f"logs-{robot}"), *more]


def test_two_robots_share_one_router_each_runs_its_own_loop_and_one_observer_sees_both(tmp_path):
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "marble.services.router", "--listen", router_ep], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert router.stdout is not None
    assert router.stdout.readline().startswith(f"router ready on {router_ep}")
    states = {"left": 0, "right": 0}
    lock = threading.Lock()

    def counter(robot: str):
        def on_state(_sample: object) -> None:
            with lock:
                states[robot] += 1
        return on_state

    observer = open_bus(BusConfig(mode="client", connect=(router_ep,)))
    procs: list[subprocess.Popen[str]] = []
    try:
        for robot in states:
            observer.subscribe(keys.state(robot), counter(robot))
        procs = [subprocess.Popen(up_argv(robot, router_ep, tmp_path, "--duration", "4", "--clock", "lockstep"),
                                  cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for robot in states]
        outs = [p.communicate(timeout=90)[0] for p in procs]
        for p, out in zip(procs, outs, strict=True):
            assert p.returncode == 0, f"marble up exited {p.returncode}:\n{out}"
        assert router.poll() is None, "a marble up with --no-router leaves the shared router running"
        time.sleep(0.2)
        with lock:
            seen = dict(states)
    finally:
        observer.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        router.terminate()
        router.wait(10)
        router.stdout.close()
    for robot in states:
        r = json.loads((tmp_path / f"{robot}.json").read_text())
        assert r["cycles"] == 4000, f"{robot}: its own plant stepped once per period for 4 simulated seconds"
        assert r["miss_rate"] == 0.0, f"{robot}: in lockstep every cycle is answered ({r['deadline_misses']})"
        assert r["collisions"] == 0, robot
        assert "router" not in r["restarts_by_service"], robot
        # one zenoh network: a client of the one router gets every robot's states, through it
        assert seen[robot] > 1000, f"the observer on the shared router saw {seen[robot]} states of {robot}"


def test_no_router_without_a_router_listening_says_what_to_do_and_starts_nothing(tmp_path):
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    t = time.monotonic()
    proc = subprocess.run(up_argv("arm1", router_ep, tmp_path, "--duration", "2"), cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"no router is listening at {router_ep}" in proc.stderr
    assert "python -m marble.services.router --listen" in proc.stderr, "the message says how to start one"
    assert not (tmp_path / "logs-arm1").exists(), "no service was started"
    assert time.monotonic() - t < 30


def _router(endpoint: str, *more: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-m", "marble.services.router", "--listen", endpoint, *more], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().startswith(f"router ready on {endpoint}")
    return proc


def test_a_robot_that_would_start_its_router_on_a_taken_port_is_told_to_share_it_and_starts_nothing(tmp_path):
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    first = _router(router_ep)
    try:
        argv = [*MARBLE, "up", "--quiet", "--no-dashboard", "--router", router_ep, "--robot", "right",
                "--duration", "2", "--log-dir", str(tmp_path / "logs-right")]
        proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert f"something already listens at {router_ep}" in proc.stderr
        assert f"--no-router --router {router_ep}" in proc.stderr, "the message says how to share it"
        assert not (tmp_path / "logs-right").exists(), "no service was started"
        assert first.poll() is None, "the first router runs on"
    finally:
        first.terminate()
        first.communicate(timeout=10)


@pytest.mark.parametrize(("if_taken", "code"), [((), 2), (("--if-taken", "stop"), 0)])
def test_a_router_whose_port_is_taken_says_what_to_do_and_exits_without_a_traceback(if_taken, code):
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    first = _router(router_ep)
    try:
        second = subprocess.run([sys.executable, "-m", "marble.services.router", "--listen", router_ep, *if_taken],
                                cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert second.returncode == code, second.stderr  # 0 under compose: restart: on-failure leaves it down
        assert f"cannot listen on {router_ep}: the port is taken" in second.stderr
        assert "MARBLE_ROUTER_PORT" in second.stderr and "--no-router" in second.stderr, "it says what to do"
        assert "Traceback" not in second.stderr and "router ready" not in second.stdout
        assert first.poll() is None, "the first router runs on"
    finally:
        first.terminate()
        first.communicate(timeout=10)
