"""``marble up --tls-dir DIR --zenoh-config acl.json5``: every child connects with the certificate of its role and
loads the ACL, so the whole embedded system runs with access control on, and nothing without credentials (or
with the wrong ones) gets a command into force.

Certificates are made in a tmp dir by deploy/zenoh/tls/make-certs.sh (conftest.py); no key is committed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from contextlib import ExitStack

import msgspec
import psutil
import pytest
from seckit import ACL, ATTACK_S, ROBOT, AxisWatch, Service, publish_repeatedly, tls_session
from testkit import eventually

from marble.messages import keys
from marble.messages import types as T
from marble.runtime.config import BusConfig, free_port
from marble.runtime.zenoh_bus import ZenohBus, open_bus
from marble.services.supervisor import router_child, service_children
from marble.services.supervisor.cli import config_from_args
from marble.tools import cli


def up(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "marble", "up", "--no-dashboard", *argv], capture_output=True,
                          text=True, timeout=60)


def test_marble_up_with_a_tls_dir_lacking_a_roles_certificate_exits_2_naming_what_to_make(tmp_path):
    proc = up("--tls-dir", str(tmp_path))
    assert proc.returncode == 2, proc
    assert f"--tls-dir {tmp_path}: missing {tmp_path / 'router.pem'}" in proc.stderr, proc.stderr
    assert "make-certs.sh" in proc.stderr and "axis2" in proc.stderr, "the command that makes them"


def test_marble_up_refuses_credentials_that_would_secure_only_its_own_session(pki):
    good, _ = pki
    proc = up("--tls-ca", str(good / "ca.pem"), "--tls-cert", str(good / "supervisor.pem"),
              "--tls-key", str(good / "supervisor.key"))
    assert proc.returncode == 2 and "give --tls-dir DIR" in proc.stderr, proc
    proc = up("--tls-dir", str(good), "--router", "tcp/127.0.0.1:7447")
    assert proc.returncode == 2 and "--router tcp/127.0.0.1:7447: with --tls-dir" in proc.stderr, proc


def test_each_child_of_marble_up_connects_with_the_certificate_of_its_own_role(pki):
    good, _ = pki
    args = cli.build_parser().parse_args(["up", "--tls-dir", str(good), "--zenoh-config", str(ACL)])
    config = config_from_args(args, embedded=True)
    assert config.router_endpoint == "tls/127.0.0.1:7447", "the router listens on TLS"
    assert config.common.bus.tls_cert == str(good / "supervisor.pem"), "the supervisor's own session"
    for child in [router_child(config), *service_children(config)]:
        argv = child.argv
        opt = {name: argv[argv.index(name) + 1] for name in ("--tls-ca", "--tls-cert", "--tls-key", "--zenoh-config")}
        assert opt == {"--tls-ca": str(good / "ca.pem"), "--tls-cert": str(good / f"{child.name}.pem"),
                       "--tls-key": str(good / f"{child.name}.key"), "--zenoh-config": str(ACL)}, child


def router_of(proc: subprocess.Popen[str]) -> psutil.Process | None:
    for p in psutil.Process(proc.pid).children(recursive=True):
        try:
            if "marble.services.router" in p.cmdline() and p.status() != psutil.STATUS_ZOMBIE:
                return p
        except psutil.Error:
            continue
    return None


def _pid(p: psutil.Process | None) -> int | None:
    return None if p is None else p.pid


@pytest.mark.integration
def test_marble_up_with_access_control_runs_the_loop_and_no_session_without_credentials_commands_the_arm(
        pki, tmp_path):
    good, rogue = pki
    port = free_port()
    router = f"tls/127.0.0.1:{port}"
    report = tmp_path / "report.json"
    system = Service("marble", "up", "--tls-dir", str(good), "--zenoh-config", str(ACL), "--router", router,
                     "--scenario", "free", "--rate", "200", "--rt-priority", "0", "--no-dashboard", "--quiet",
                     "--report", str(report), "--log-dir", str(tmp_path / "logs"))
    attack_base = 1_000_000  # the supervisor's own seq stays far below
    try:
        system.wait_ready(60.0)
        with ExitStack() as stack:
            def session(cfg: BusConfig) -> ZenohBus:
                return stack.enter_context(open_bus(cfg))

            watch = AxisWatch()
            watch.attach(session(tls_session(good, "observer", router, "client")))
            supervisor: list[T.Health] = []
            dec = msgspec.msgpack.Decoder(T.Health)
            session(tls_session(good, "observer", router, "client")).subscribe(
                keys.health(ROBOT, "supervisor"), lambda s: supervisor.append(dec.decode(s.payload)))
            assert eventually(lambda: any(e.cmd_seq > 0 and not e.holding for e in watch.efforts), 20.0), (
                "with every child on its own certificate and the ACL, the supervisor's commands are in force")

            with pytest.raises(ConnectionError):
                open_bus(BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
            attackers = {
                "an anonymous peer (no credentials)": session(BusConfig(connect=(f"tcp/127.0.0.1:{port}",))),
                "a forged supervisor (another CA)": session(tls_session(rogue, "supervisor", router, acl=False)),
                "the operator on direct links (wrong role)": session(tls_session(good, "operator", router,
                                                                                  acl=False)),
            }
            assert eventually(lambda: len(attackers["the operator on direct links (wrong role)"].peers()) >= 4,
                              10.0), "the operator links to the services directly: each child's ACL must stop it"
            for i, (who, bus) in enumerate(attackers.items()):
                first = attack_base * (i + 1)
                efforts, health = watch.window(ATTACK_S, publish_repeatedly(bus, keys.impedance(ROBOT), first),
                                               min_efforts=100)
                seqs = {e.cmd_seq for e in efforts}
                assert len(efforts) >= 100 and max(seqs) > 0, f"the loop runs on the supervisor's commands: {who}"
                assert max(seqs) < attack_base and all(h.cmd_seq < attack_base for h in health), (
                    f"{who}: none of its commands is ever in force or acknowledged (saw {sorted(seqs)[-3:]})")
                assert all(h.rejected == 0 for h in health), f"{who}: its commands never reach the axis's decoder"

            # the router stopped cleanly by someone else comes back, with its own certificate
            old_router = router_of(system.proc)
            assert old_router is not None
            old_router.send_signal(signal.SIGTERM)
            t_stop = time.monotonic()
            assert eventually(lambda: _pid(router_of(system.proc)) not in (None, old_router.pid), 20.0, 0.1), (
                "marble up starts a new router")

            def joined() -> bool:
                try:
                    fresh = session(tls_session(good, "observer", router, "client"))
                except ConnectionError:
                    return False
                return bool(fresh.routers())

            assert eventually(joined, 20.0, 0.25), "a new TLS session links to the restarted router"
            print(f"router back through TLS {time.monotonic() - t_stop:.2f} s after its SIGTERM")
            assert eventually(lambda: bool(supervisor) and supervisor[-1].figures.get("targets_reached", 0) >= 1,
                              30.0), "the arm reaches its first target under access control"
    finally:
        code = system.stop()
    assert code == 0, f"marble up exits cleanly: {system.lines[-20:]}"
    r = json.loads(report.read_text())
    print(f"marble up with ACL + mutual TLS: {r['cycles']} cycles, {r['targets_reached']} targets, "
          f"miss rate {100 * r['miss_rate']:.2f} %, restarts {r['restarts_by_service']}")
    assert r["targets_reached"] >= 1 and r["cycles"] > 1000, r
    assert r["restarts_by_service"] == {"router": 1}, "only the stopped router was restarted"
    assert r["rejected_messages"] == 0, "nothing an attacker sent reached any service's decoder"
    assert r["speed_bound_violations"] == 0
