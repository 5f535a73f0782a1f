"""Typed bus configuration, its command-line arguments, and its rendering into a zenoh configuration.

Topology (measured with eclipse-zenoh 1.10.2 on loopback, see `to_zenoh_json`): one router
(`python -m marble.services.router`) that every service connects to, services in `peer` mode with a listen endpoint
of their own. The router introduces the peers to each other (gossip scouting) and they open direct links, so
real-time traffic goes peer to peer and keeps flowing when the router dies or restarts.

Security (off by default; deploy/zenoh/acl/README.md): zenoh enforces access control on the node that holds
it, per link. Peers link to each other directly, so the router alone cannot stop a session that dials a peer:
every node needs authentication on its own listen endpoints, and, for per-role rules between services, its
own copy of the ACL with mutual TLS (a certificate's common name is known on both ends of a link; a
user-password login only to the node that accepted it).
"""

from __future__ import annotations

import argparse
import os
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
# Port 0: the OS picks a free port; gossip then advertises the real one to the other peers.
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
# With TLS the defaults move to tls/ (and only tls links are accepted, see `BusConfig.tls`).
DEFAULT_TLS_ROUTER_ENDPOINT = "tls/127.0.0.1:7447"
DEFAULT_TLS_PEER_LISTEN = "tls/127.0.0.1:0"
DEFAULT_LEASE_MS = 1000
LEASE_ENV = "MARBLE_LEASE_MS"  # what --lease-ms defaults to when set
# Connection retry to the `connect` endpoints (the router): bounded at 1 s so a restarted router is back in
# about a second, whatever its downtime (zenoh's default backoff grows to 4 s).
RETRY_PERIOD_INIT_MS = 250
RETRY_PERIOD_MAX_MS = 1000
# Express (real-time) messages waiting per link: zenoh's default of 2 dropped the third of a burst sent from one
# callback, after blocking that callback for its drop timeout (1 ms): a process of several axes lost efforts, and
# a recorder beside the plant lost a few per minute (tests/runtime: a burst of 3 per sample, 3000 samples: 2036 of
# 9000 arrived with 2, 9000 with 16). 16 is zenoh's maximum; the batches behind it are allocated lazily.
REALTIME_QUEUE = 16


@dataclass(frozen=True, slots=True)
class BusConfig:
    """How one process joins the bus.

    mode: "peer" for services (direct links to other peers), "client" for tools that only need the
      router (all traffic through it), "router" for the router service itself.
    connect: endpoints to connect to, e.g. ("tcp/127.0.0.1:7447",) - the router.
    listen: endpoints to accept connections on. Empty means: peers listen on tcp/127.0.0.1:0 (a free
      port; required for direct peer links, see `to_zenoh_json`), routers on tcp/127.0.0.1:7447,
      clients nowhere. Give e.g. "tcp/0.0.0.0:0" only when other hosts must reach this process.
    lowlatency: zenoh's low-latency transport (no batching pipeline, QoS off; RTT p50 ~15 % lower).
      Set it on every node, router included: mixed settings still connect and carry 100 Hz traffic,
      but low-latency clients through a default router were measured losing about half of 1 kHz cycles.
    lease_ms: link lease. A process that hangs (SIGSTOP, GIL deadlock) is declared gone after about one
      lease; a killed one at once (its socket closes). Zenoh's default is 10 000 ms.
    multicast: UDP multicast scouting. Off: discovery goes through `connect` endpoints and gossip only.

    Security (all off by default; see deploy/zenoh/acl/README.md):
    config_file: a zenoh json5 file (e.g. deploy/zenoh/acl/acl.json5: access control) under the generated
      configuration: every setting above wins over the file, the file supplies everything else.
    user, password: this node's login (zenoh usrpwd) on the links it opens.
    users_file: a "user:password" line per login this node accepts on the links others open to it. Once
      set, a session without a valid login cannot link to this node at all.
    tls_ca, tls_cert, tls_key: PEM paths for mutual TLS: this node's certificate (its common name is its
      role in the ACL) and the CA that must have signed the other end's. With them, only tls/ links are
      made or accepted, and the default listen endpoints are tls/ (`listen_endpoints`).
    """

    mode: Mode = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    lowlatency: bool = False
    lease_ms: int = DEFAULT_LEASE_MS
    multicast: bool = False
    config_file: str | None = None
    user: str | None = None
    password: str | None = field(default=None, repr=False)
    users_file: str | None = None
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.lease_ms < 100:
            raise ValueError(f"lease_ms must be >= 100 ms, got {self.lease_ms}")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client needs at least one connect endpoint (the router)")
        if (self.user is None) != (self.password is None):
            raise ValueError("user and password go together (a login needs both)")
        tls = (self.tls_ca, self.tls_cert, self.tls_key)
        if any(t is not None for t in tls) and not all(tls):
            raise ValueError("mutual TLS needs all three of tls_ca, tls_cert and tls_key")
        if self.tls:
            plain = [e for e in (*self.connect, *self.listen) if not e.startswith("tls/")]
            if plain:
                raise ValueError(f"with TLS every endpoint must be tls/...: {plain}")

    @property
    def tls(self) -> bool:
        return self.tls_cert is not None

    def listen_endpoints(self) -> tuple[str, ...]:
        if self.listen:
            return self.listen
        if self.tls:
            return {"peer": (DEFAULT_TLS_PEER_LISTEN,), "router": (DEFAULT_TLS_ROUTER_ENDPOINT,), "client": ()}[
                self.mode
            ]
        return {"peer": (DEFAULT_PEER_LISTEN,), "router": (DEFAULT_ROUTER_ENDPOINT,), "client": ()}[self.mode]

    def to_zenoh_json(self) -> dict[str, Any]:
        """The zenoh configuration as a JSON-able dict (`zenoh.Config.from_json5(json.dumps(...))`).

        Gossip scouting is ON and every peer listens (`listen_endpoints`): the router introduces the peers, which then
        link directly, so the loop's data never crosses the router and survives its death (zenoh 1.10.2 routers do
        not relay between two peers: with gossip off, or no peer listening, no data flows at all). Shared memory is
        off: no gain for ~100-B messages. The measurements: docs/performance.md, "Why the code is as it is".

        Security settings appear only when set, so the default rendering has none. `config_file` is not
        rendered: `zenoh_bus.zenoh_config` reads it and lays this dict over it, leaf by leaf.
        """
        retry = {
            "period_init_ms": RETRY_PERIOD_INIT_MS,
            "period_max_ms": RETRY_PERIOD_MAX_MS,
            "period_increase_factor": 2,
        }
        link: dict[str, Any] = {"tx": {"lease": self.lease_ms, "queue": {"size": {"real_time": REALTIME_QUEUE}}}}
        transport: dict[str, Any] = {
            "link": link,
            "unicast": {"lowlatency": self.lowlatency, "qos": {"enabled": not self.lowlatency}},
            "shared_memory": {"enabled": False},
        }
        usrpwd: dict[str, Any] = {}
        if self.user is not None:
            usrpwd.update(user=self.user, password=self.password)
        if self.users_file is not None:
            usrpwd["dictionary_file"] = self.users_file
        # Only the greater zid of two peers dials the other. Two peers that dial each other at once hold two links
        # in one transport: with logins on they may end with no link at all (zenoh issue #2577; measured: 6 of 34
        # joins, none healed within 30 s; 0 of 36 with one dialer), and a lease that expires on one side only (a
        # process stalled past the lease) can leave the transport split for good: the other side's data no longer
        # routed to it (zenoh issue #2806; seen here as a peer that never heard the supervisor again after a
        # partition healed).
        gossip: dict[str, Any] = {"enabled": True, "multihop": False,
                                  "autoconnect_strategy": {"peer": {"to_router": "always", "to_peer": "greater-zid"}}}
        if usrpwd:
            transport["auth"] = {"usrpwd": usrpwd}
        if self.tls:
            # The same certificate for both ends of a link: the common name is the role either way.
            link["protocols"] = ["tls"]
            link["tls"] = {
                "root_ca_certificate": self.tls_ca,
                "listen_certificate": self.tls_cert,
                "listen_private_key": self.tls_key,
                "connect_certificate": self.tls_cert,
                "connect_private_key": self.tls_key,
                "enable_mtls": True,
            }
        return {
            "mode": self.mode,
            "connect": {"endpoints": list(self.connect), "retry": retry},
            "listen": {"endpoints": list(self.listen_endpoints())},
            "scouting": {
                "multicast": {"enabled": self.multicast},
                "gossip": gossip,
            },
            "transport": transport,
        }


def _split_endpoints(text: str) -> tuple[str, ...]:
    return tuple(e.strip() for e in text.split(",") if e.strip())


_TRUE = frozenset({"1", "true", "yes", "on"})


class _EndpointsAction(argparse.Action):
    """`--connect A --connect B,C` -> (A, B, C); the first use replaces the (environment) default."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        current = getattr(namespace, self.dest)
        if current is self.default:
            current = ()
        setattr(namespace, self.dest, (*current, *_split_endpoints(str(values))))


def _read_secret(path: str) -> str:
    """The first line of a password file (so a trailing newline is not part of the password)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read password file {path!r}: {exc.strerror}") from None
    if not lines or not lines[0]:
        raise argparse.ArgumentTypeError(f"password file {path!r} is empty")
    return lines[0]


def _env_path(name: str) -> str | None:
    return os.environ.get(name) or None


def add_bus_arguments(parser: argparse.ArgumentParser, *, fixed_mode: Mode | None = None) -> None:
    """Add --connect, --listen, --mode, --lowlatency and --lease-ms, and the security options.

    This is the edge where the environment is read: MARBLE_CONNECT, MARBLE_LISTEN (comma-separated),
    MARBLE_MODE and MARBLE_LOWLATENCY (1/true/yes/on) supply the defaults; options override them.
    With `fixed_mode` (e.g. the router) there is no --mode option and MARBLE_MODE is ignored.
    Security: --zenoh-config, --user, --password-file, --users-file, --tls-ca, --tls-cert, --tls-key, with
    defaults from MARBLE_ZENOH_CONFIG, MARBLE_ZENOH_USER, MARBLE_ZENOH_PASSWORD_FILE, MARBLE_ZENOH_USERS_FILE,
    MARBLE_TLS_CA, MARBLE_TLS_CERT and MARBLE_TLS_KEY. The password is read from its file here (never given
    on the command line, where `ps` would show it).
    """
    env = os.environ
    group = parser.add_argument_group("bus (zenoh)")
    group.add_argument(
        "--connect",
        action=_EndpointsAction,
        default=_split_endpoints(env.get("MARBLE_CONNECT", "")),
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447; repeatable or comma-separated "
        "(default: $MARBLE_CONNECT)",
    )
    mode = fixed_mode or env.get("MARBLE_MODE", "peer")
    group.add_argument(
        "--listen",
        action=_EndpointsAction,
        default=_split_endpoints(env.get("MARBLE_LISTEN", "")),
        metavar="ENDPOINT",
        help="endpoint to listen on; repeatable or comma-separated (default: $MARBLE_LISTEN, else "
        + (f"{DEFAULT_ROUTER_ENDPOINT})" if mode == "router" else f"{DEFAULT_PEER_LISTEN} for a peer)"),
    )
    if fixed_mode is None:
        group.add_argument(
            "--mode",
            choices=MODES,
            default=mode,
            help="zenoh mode: peer for services, client for tools (default: $MARBLE_MODE, else peer)",
        )
    else:
        parser.set_defaults(mode=fixed_mode)
    group.add_argument(
        "--lowlatency",
        action=argparse.BooleanOptionalAction,
        default=env.get("MARBLE_LOWLATENCY", "").strip().lower() in _TRUE,
        help="zenoh low-latency transport; must match on every node, router included (default: $MARBLE_LOWLATENCY)",
    )
    group.add_argument(
        "--lease-ms",
        type=int,
        default=env.get(LEASE_ENV) or DEFAULT_LEASE_MS,  # (a string from the environment: parsed as given)
        help="link lease in ms: a hung process is declared gone after about this long (default: $MARBLE_LEASE_MS "
        f"or {DEFAULT_LEASE_MS})",
    )
    sec = parser.add_argument_group("bus security (zenoh; see deploy/zenoh/acl/README.md)")
    sec.add_argument(
        "--zenoh-config",
        default=_env_path("MARBLE_ZENOH_CONFIG"),
        metavar="PATH",
        help="zenoh json5 file under the generated configuration, e.g. deploy/zenoh/acl/acl.json5 "
        "(default: $MARBLE_ZENOH_CONFIG)",
    )
    sec.add_argument(
        "--user",
        default=env.get("MARBLE_ZENOH_USER") or None,
        help="login of this node on the links it opens (default: $MARBLE_ZENOH_USER)",
    )
    sec.add_argument(
        "--password-file",
        dest="password",
        type=_read_secret,
        default=_env_path("MARBLE_ZENOH_PASSWORD_FILE"),
        metavar="PATH",
        help="file whose first line is the password of --user (default: $MARBLE_ZENOH_PASSWORD_FILE)",
    )
    sec.add_argument(
        "--users-file",
        default=_env_path("MARBLE_ZENOH_USERS_FILE"),
        metavar="PATH",
        help="'user:password' lines: the logins this node accepts; without one, no link "
        "(default: $MARBLE_ZENOH_USERS_FILE)",
    )
    for name, what in (("ca", "CA certificate the other end must be signed by"),
                       ("cert", "this node's certificate (common name = its role)"),
                       ("key", "this node's private key")):
        sec.add_argument(
            f"--tls-{name}",
            default=_env_path(f"MARBLE_TLS_{name.upper()}"),
            metavar="PEM",
            help=f"mutual TLS: {what}; all three or none (default: $MARBLE_TLS_{name.upper()})",
        )


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """The `BusConfig` for arguments added by `add_bus_arguments`."""
    return BusConfig(
        mode=cast(Mode, args.mode),
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        lowlatency=bool(args.lowlatency),
        lease_ms=int(args.lease_ms),
        config_file=getattr(args, "zenoh_config", None),
        user=getattr(args, "user", None),
        password=getattr(args, "password", None),
        users_file=getattr(args, "users_file", None),
        tls_ca=getattr(args, "tls_ca", None),
        tls_cert=getattr(args, "tls_cert", None),
        tls_key=getattr(args, "tls_key", None),
    )


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for a private router, a viewer, a test)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def not_listening(endpoint: str, timeout_s: float = 0.5) -> str | None:
    """Why a TCP connection to a ``tcp/`` or ``tls/`` endpoint does not open right now (e.g. "Connection refused"),
    or None when it opens. Other endpoints (e.g. ``unixsock-stream/``) are not checked: None."""
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "tls") or ":" not in address:
        return None
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return None
    except (OSError, ValueError) as exc:
        return (exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)) or type(exc).__name__
