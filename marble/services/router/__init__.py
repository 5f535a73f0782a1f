"""The zenoh router every marble process connects to: a zenoh session in `router` mode (no zenohd binary).

It introduces peers to each other (gossip), after which their traffic flows peer to peer and survives the
router's death; it also serves clients, whose traffic does go through it.

Key expressions: reads and writes none of its own.

    python -m marble.services.router --listen tcp/127.0.0.1:7447 [--lowlatency]

Prints `router ready on <endpoints>` to stdout once listening (its logs go to stderr), runs until SIGINT/SIGTERM,
exits 0 after closing.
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


def main(config: BusConfig, stop: threading.Event | None = None, health_file: str | None = None) -> int:
    """Run the router until `stop` is set or SIGINT/SIGTERM arrives; returns the exit code. ``health_file``
    (default ``$MARBLE_HEALTH_FILE``): refreshed every 0.5 s while it runs (marble.runtime.heartbeat)."""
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


def parse_args(argv: list[str] | None = None) -> BusConfig:
    """The router's command line; sets up this process's logging (--log-level, --log-format) too."""
    parser = argparse.ArgumentParser(prog="python -m marble.services.router", description="marble's zenoh router")
    add_bus_arguments(parser, fixed_mode="router")
    add_log_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level, args.log_format == "json")
    return replace(bus_config_from_args(args), mode="router")
