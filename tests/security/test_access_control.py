"""Access control on a running system: the router, the plant and the axis workers as processes on loopback, with
deploy/zenoh/acl/acl.json5 loaded and authentication on; sessions in this process attack them.

"Takes effect" is read from the axis itself: an impedance command it accepts is echoed in every AxisEffort
(`cmd_seq`, `holding=False`) and in its health (`cmd_seq`). A command stopped by access control never
reaches the axis's decoder, so it is not even counted as rejected (`Health.rejected` stays 0).

Certificates are made in a tmp dir by deploy/zenoh/tls/make-certs.sh (conftest.py); no key is committed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import msgspec
import pytest
from seckit import (
    ACL,
    ATTACK_S,
    ROBOT,
    ROLES,
    AxisWatch,
    Service,
    publish_repeatedly,
    tls_files,
    tls_session,
)
from testkit import eventually

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.config import BusConfig, Mode, free_port
from marble.runtime.zenoh_bus import ZenohBus, open_bus

pytestmark = pytest.mark.integration


def task(seq: int) -> bytes:
    return encode(T.TaskCommand(seq=seq, stamp_s=time.time(), kind="reach", target=(0.5, 0.2, 0.8)))


@contextmanager
def running(services: list[tuple[str, list[str]]]) -> Iterator[list[Service]]:
    """Start the services in order (each ready before the next), stop them in reverse; all must exit 0."""
    started: list[Service] = []
    try:
        for module, args in services:
            started.append(Service(module, *args))
            started[-1].wait_ready()
        yield started
    finally:
        codes = {s.module: s.stop() for s in reversed(started)}
    assert all(c == 0 for c in codes.values()), f"every service exits cleanly on SIGTERM: {codes}"


def assert_never_takes_effect(watch: AxisWatch, who: str, attack: Callable[[], None]) -> None:
    """`attack` publishes for ATTACK_S and while the axis answers at least 100 states (a loaded machine slows
    the loop down): none of it may be in force at any of them."""
    efforts, health = watch.window(ATTACK_S, attack, min_efforts=100)
    assert len(efforts) >= 100 and health, f"the loop keeps running while {who} attacks ({len(efforts)} efforts)"
    accepted = sorted({e.cmd_seq for e in efforts if e.cmd_seq != -1 or not e.holding})
    assert not accepted, f"{who}: no impedance command takes effect, the axis keeps holding (saw cmd_seq {accepted})"
    assert all(h.cmd_seq == -1 for h in health), f"{who}: the axis acknowledges no command"
    assert all(h.rejected == 0 for h in health), f"{who}: the command never reached the axis's decoder"


def tls_args(pki_dir: Path, role: str) -> list[str]:
    ca, cert, key = tls_files(pki_dir, role)
    return ["--zenoh-config", str(ACL), "--tls-ca", ca, "--tls-cert", cert, "--tls-key", key]


def test_with_mutual_tls_only_the_supervisor_role_commands_the_axis(pki: tuple[Path, Path]) -> None:
    good, rogue = pki
    port = free_port()
    router = f"tls/127.0.0.1:{port}"
    services = [
        ("marble.services.router", ["--listen", router, *tls_args(good, "router")]),
        ("marble.services.plant", ["--connect", router, "--rate", "200", *tls_args(good, "plant")]),
        *[("marble.services.axis", ["--axis", str(i), "--connect", router, *tls_args(good, f"axis{i}")])
          for i in range(3)],
    ]

    def member(role: str, mode: Mode = "peer", acl: bool = True) -> ZenohBus:
        return stack.enter_context(open_bus(tls_session(good, role, router, mode, acl)))

    with running(services), ExitStack() as stack:
        watch = AxisWatch()
        watch.attach(member("observer", "client"))
        assert eventually(lambda: len(watch.efforts) > 20 and len(watch.health) > 0, 10.0), (
            "with access control on, states reach the axis and its efforts reach an authorised observer")
        assert all(e.holding and e.cmd_seq == -1 for e in watch.efforts), "no command yet: the axis holds"

        # 1. No credentials: a plain tcp session cannot open a link to the router's TLS endpoint.
        with pytest.raises(ConnectionError):
            open_bus(BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
        anonymous = stack.enter_context(open_bus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",))))
        assert_never_takes_effect(watch, "an anonymous peer",
                                  publish_repeatedly(anonymous, keys.impedance(ROBOT), 1000))
        assert anonymous.routers() == [] and anonymous.peers() == [], "the anonymous peer is linked to nothing"

        # 2. A forged identity: a certificate that says "supervisor", signed by another CA.
        with pytest.raises(ConnectionError):
            open_bus(tls_session(rogue, "supervisor", router, "client", acl=False))
        forged = stack.enter_context(open_bus(tls_session(rogue, "supervisor", router, acl=False)))
        assert_never_takes_effect(watch, "a forged supervisor",
                                  publish_repeatedly(forged, keys.impedance(ROBOT), 2000))
        assert forged.routers() == [] and forged.peers() == [], "the forged supervisor is linked to nothing"

        # 3. Authenticated, wrong role: the operator, through the router and on a direct link to the axis.
        op_client = member("operator", "client", acl=False)
        assert_never_takes_effect(watch, "the operator through the router",
                                  publish_repeatedly(op_client, keys.impedance(ROBOT), 3000))
        op_peer = member("operator", acl=False)
        assert eventually(lambda: len(op_peer.peers()) >= 4, 10.0), (
            "the operator peer has direct links to the plant and the axes: the axis's own ACL is what stops it")
        assert_never_takes_effect(watch, "the operator on a direct link",
                                  publish_repeatedly(op_peer, keys.impedance(ROBOT), 4000))

        # 4. Task commands only from authenticated clients with the operator role.
        supervisor = member("supervisor")
        assert eventually(lambda: len(supervisor.peers()) >= 4, 10.0), "the supervisor links to the plant and axes"
        tasks: list[int] = []
        task_dec = msgspec.msgpack.Decoder(T.TaskCommand)
        supervisor.subscribe(keys.task(ROBOT), lambda s: tasks.append(task_dec.decode(s.payload).seq))
        observer_pub = member("observer", "client").publisher(keys.task(ROBOT))
        op_task = op_client.publisher(keys.task(ROBOT))
        time.sleep(0.5)
        for seq in range(5):
            observer_pub.put(task(100 + seq))
            op_task.put(task(200 + seq))
            time.sleep(0.05)
        assert eventually(lambda: 200 in tasks and 204 in tasks, 2.0), f"the operator's tasks arrive: {tasks}"
        assert not [s for s in tasks if s < 200], f"an observer (authenticated, not operator) sends no task: {tasks}"

        # 5. The supervisor role commands the axis: every command is acknowledged and the axis stops holding.
        efforts, health = watch.window(1.0, publish_repeatedly(supervisor, keys.impedance(ROBOT), 1), min_efforts=50)
        live = [e for e in efforts if e.cmd_seq > 0]
        assert live and all(not e.holding for e in live[-20:]), (
            f"the supervisor's command is in force ({len(efforts)} efforts, health {health[-1:]})")
        assert max(h.cmd_seq for h in health) >= 1, "the axis acknowledges the supervisor's commands in its health"
        assert all(e.cmd_seq < 1000 for e in watch.efforts), "no attacker's command was ever in force"
        on_time = watch.deadlines[-1].on_time[0] if watch.deadlines else 0
        assert on_time > 100, f"the axis's efforts reach the plant on time through its ACL ({on_time})"


def test_with_logins_a_session_without_credentials_cannot_command_the_axis(tmp_path: Path) -> None:
    """User-password profile: every node accepts only the logins in its users file; the router's ACL limits
    what a client may publish. (Roles between peers need mutual TLS: see deploy/zenoh/acl/README.md.)"""
    logins = {role: f"pw-{role}-{i}" for i, role in enumerate(ROLES)}
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in logins.items()))
    for role, password in logins.items():
        (tmp_path / f"{role}.pw").write_text(password + "\n")

    def login_args(role: str) -> list[str]:
        return ["--user", role, "--password-file", str(tmp_path / f"{role}.pw"), "--users-file", str(users)]

    port = free_port()
    router = f"tcp/127.0.0.1:{port}"
    services = [
        ("marble.services.router", ["--listen", router, "--zenoh-config", str(ACL), "--users-file", str(users)]),
        ("marble.services.plant", ["--connect", router, "--rate", "200", *login_args("plant")]),
        *[("marble.services.axis", ["--axis", str(i), "--connect", router, *login_args(f"axis{i}")]) for i in range(3)],
    ]

    def session(mode: Mode, user: str | None = None, password: str | None = None) -> BusConfig:
        return BusConfig(mode=mode, connect=(router,), user=user, password=password,
                         users_file=None if user is None else str(users))

    with running(services), ExitStack() as stack:
        watch = AxisWatch()
        watch.attach(stack.enter_context(open_bus(session("client", "observer", logins["observer"]))))
        assert eventually(lambda: len(watch.efforts) > 20 and len(watch.health) > 0, 10.0), (
            "with logins on, states reach the axis and its efforts reach an observer")

        with pytest.raises(ConnectionError):
            open_bus(session("client"))
        with pytest.raises(ConnectionError):
            open_bus(session("client", "supervisor", "not-the-password"))
        anonymous = stack.enter_context(open_bus(session("peer")))
        assert_never_takes_effect(watch, "a peer without a login",
                                  publish_repeatedly(anonymous, keys.impedance(ROBOT), 1000))
        assert anonymous.routers() == [] and anonymous.peers() == [], "a session without a login links to nothing"

        operator = stack.enter_context(open_bus(session("client", "operator", logins["operator"])))
        assert_never_takes_effect(watch, "the operator's client (router ACL)",
                                  publish_repeatedly(operator, keys.impedance(ROBOT), 2000))

        supervisor = stack.enter_context(open_bus(session("peer", "supervisor", logins["supervisor"])))
        assert eventually(lambda: len(supervisor.peers()) >= 4, 10.0), "the supervisor links to the plant and axes"
        efforts, health = watch.window(1.0, publish_repeatedly(supervisor, keys.impedance(ROBOT), 1), min_efforts=50)
        live = [e for e in efforts if e.cmd_seq > 0]
        assert live and all(not e.holding for e in live[-20:]), (
            f"the supervisor's command is in force ({len(efforts)} efforts, health {health[-1:]})")
        assert max(h.cmd_seq for h in health) >= 1, "the axis acknowledges the supervisor's commands"
        assert all(e.cmd_seq < 1000 for e in watch.efforts), "no command without the right login was ever in force"
