"""The zenoh router every marble process connects to: a zenoh session in `router` mode (no zenohd binary).

It introduces peers to each other (gossip), after which their traffic flows peer to peer and survives the
router's death; it also serves clients, whose traffic does go through it.

Key expressions: reads and writes none of its own.

    python -m marble.services.router --listen tcp/127.0.0.1:7447 [--lowlatency]

Prints `router ready on <endpoints>` to stdout once listening (its logs go to stderr), runs until SIGINT/SIGTERM,
exits 0 after closing. A listen port that is taken (another router: perhaps another robot's) is said with what to
do, and exits 2, or with ``--if-taken stop`` 0: under compose (``restart: on-failure``) a restart cannot free the
port, so the container stays down instead of restarting forever.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
from dataclasses import replace

from marble.runtime import BusConfig, add_bus_arguments, bus_config_from_args, open_bus
from marble.runtime.heartbeat import HEALTH_FILE_ENV, Heartbeat
from marble.runtime.logs import add_log_arguments, setup_logging
from marble.runtime.service import ready

log = logging.getLogger(__name__)

EXIT_PORT_TAKEN = 2  # --if-taken fail: the port is taken (a setting to change, not a crash)
IF_TAKEN = ("fail", "stop")


def port_taken(exc: Exception) -> bool:
    """Whether zenoh's listener failed because its address is in use (errno 98, EADDRINUSE)."""
    text = str(exc)
    return "Address already in use" in text or "os error 98" in text


def taken_message(endpoints: list[str]) -> str:
    where = ", ".join(endpoints)
    return (f"cannot listen on {where}: the port is taken (another router: perhaps another robot's, or another "
            f"`marble up`). Share that router (marble up --no-router --router {endpoints[0] if endpoints else '...'}; "
            "under compose start the robot's services without a router: docs/deploy.md, \"Several robots\"), or "
            "listen on another port (--listen; compose: MARBLE_ROUTER_PORT)")


def main(config: BusConfig, stop: threading.Event | None = None, health_file: str | None = None,
         if_taken: str = "fail") -> int:
    """Run the router until `stop` is set or SIGINT/SIGTERM arrives; returns the exit code. ``health_file``
    (default ``$MARBLE_HEALTH_FILE``): refreshed every 0.5 s while it runs (marble.runtime.heartbeat).
    ``if_taken``: what a taken listen port returns, "fail" (2) or "stop" (0: nothing for a restart to fix)."""
    path = os.environ.get(HEALTH_FILE_ENV, "") if health_file is None else health_file
    heartbeat = Heartbeat(path) if path else None
    config = replace(config, mode="router")
    stop = stop if stop is not None else threading.Event()
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda *_: stop.set())
    try:
        bus = open_bus(config)
    except ConnectionError as exc:
        if port_taken(exc):
            stays = "; this router stays stopped (exit 0: a restart cannot free the port)" if if_taken == "stop" \
                else ""
            log.error("%s%s", taken_message(list(config.listen_endpoints())), stays)
            return 0 if if_taken == "stop" else EXIT_PORT_TAKEN
        log.error("router failed to start: %s", exc)
        return 1
    try:
        endpoints = ', '.join(config.listen_endpoints())
        ready(f"router ready on {endpoints}")
        while True:
            if heartbeat is not None:
                heartbeat.beat(True, f"routing on {endpoints}")
            if stop.wait(0.5):  # a timed wait keeps signal handlers responsive
                break
    finally:
        bus.close()
    return 0


def parse_args(argv: list[str] | None = None) -> tuple[BusConfig, str]:
    """The router's command line (its bus, ``--if-taken``); sets up this process's logging (--log-level,
    --log-format) too."""
    parser = argparse.ArgumentParser(prog="python -m marble.services.router", description="marble's zenoh router")
    add_bus_arguments(parser, fixed_mode="router")
    parser.add_argument("--if-taken", choices=IF_TAKEN, default="fail",
                        help="a listen port that is taken: say so and exit 2 (fail), or exit 0 (stop: for restart "
                        "policies that restart failures, e.g. compose's on-failure) (default: fail)")
    add_log_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level, args.log_format == "json")
    return replace(bus_config_from_args(args), mode="router"), args.if_taken
