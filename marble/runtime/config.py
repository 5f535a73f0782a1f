"""Typed bus configuration, its command-line arguments, and its rendering into a zenoh configuration.

Topology (measured with eclipse-zenoh 1.10.2 on loopback, see `to_zenoh_json`): one router
(`python -m services.router`) that every service connects to, services in `peer` mode with a listen endpoint
of their own. The router introduces the peers to each other (gossip scouting) and they open direct links, so
real-time traffic goes peer to peer and keeps flowing when the router dies or restarts.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, cast

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
# Port 0: the OS picks a free port; gossip then advertises the real one to the other peers.
DEFAULT_PEER_LISTEN = "tcp/127.0.0.1:0"
DEFAULT_LEASE_MS = 1000
# Connection retry to the `connect` endpoints (the router): bounded at 1 s so a restarted router is back in
# about a second, whatever its downtime (zenoh's default backoff grows to 4 s).
RETRY_PERIOD_INIT_MS = 250
RETRY_PERIOD_MAX_MS = 1000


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
    """

    mode: Mode = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    lowlatency: bool = False
    lease_ms: int = DEFAULT_LEASE_MS
    multicast: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.lease_ms < 100:
            raise ValueError(f"lease_ms must be >= 100 ms, got {self.lease_ms}")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client needs at least one connect endpoint (the router)")

    def listen_endpoints(self) -> tuple[str, ...]:
        if self.listen:
            return self.listen
        return {"peer": (DEFAULT_PEER_LISTEN,), "router": (DEFAULT_ROUTER_ENDPOINT,), "client": ()}[self.mode]

    def to_zenoh_json(self) -> dict[str, Any]:
        """The zenoh configuration as a JSON-able dict (`zenoh.Config.from_json5(json.dumps(...))`).

        Gossip scouting is ON, and every peer listens (`listen_endpoints`). Measured on loopback with
        multicast off, router + two peers that only `connect` to the router:
        - gossip on, peers listening: the router tells each peer the other's locator, they open a direct
          TCP link within ~1 s (`peers_zid()` lists each other). 200 KB published A->B moved ~1.4 KB over
          the router's sockets: the data goes direct. After SIGKILL of the router the stream went on with
          no gap; a restarted router was rejoined within ~1 s, and a peer started afterwards still found
          the others.
        - gossip off, or no listen endpoint on either peer: NO data at all between the two peers. zenoh
          1.10.2 routers do not relay between two peers (no failover brokering); only clients are routed.
        - one peer listening is enough (the other dials it); a client is always served through the router.
        Multihop gossip is not needed: every peer is one hop from the router.

        Shared memory is off: no gain for the ~100-B control messages, and its pool is not reclaimed.
        """
        retry = {
            "period_init_ms": RETRY_PERIOD_INIT_MS,
            "period_max_ms": RETRY_PERIOD_MAX_MS,
            "period_increase_factor": 2,
        }
        return {
            "mode": self.mode,
            "connect": {"endpoints": list(self.connect), "retry": retry},
            "listen": {"endpoints": list(self.listen_endpoints())},
            "scouting": {
                "multicast": {"enabled": self.multicast},
                "gossip": {"enabled": True, "multihop": False},
            },
            "transport": {
                "link": {"tx": {"lease": self.lease_ms}},
                "unicast": {"lowlatency": self.lowlatency, "qos": {"enabled": not self.lowlatency}},
                "shared_memory": {"enabled": False},
            },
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


def add_bus_arguments(parser: argparse.ArgumentParser, *, fixed_mode: Mode | None = None) -> None:
    """Add --connect, --listen, --mode, --lowlatency and --lease-ms.

    This is the edge where the environment is read: MARBLE_CONNECT, MARBLE_LISTEN (comma-separated),
    MARBLE_MODE and MARBLE_LOWLATENCY (1/true/yes/on) supply the defaults; options override them.
    With `fixed_mode` (e.g. the router) there is no --mode option and MARBLE_MODE is ignored.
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
        default=DEFAULT_LEASE_MS,
        help="link lease in ms: a hung process is declared gone after about this long (default: %(default)s)",
    )


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """The `BusConfig` for arguments added by `add_bus_arguments`."""
    return BusConfig(
        mode=cast(Mode, args.mode),
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        lowlatency=bool(args.lowlatency),
        lease_ms=int(args.lease_ms),
    )
