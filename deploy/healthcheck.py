"""Container healthcheck: is the marble service SERVICE alive on the bus, as the rest of the system sees it?

    python /opt/marble-deploy/healthcheck.py plant        (robot, endpoints, lowlatency: from MARBLE_* env)
    python /opt/marble-deploy/healthcheck.py router

A service is healthy when its liveliness token ``marble/<robot>/alive/<service>`` is declared AND it
published a health message ``marble/<robot>/health/<service>`` within the window (every service publishes
one every 0.5 s): the token proves the process holds a zenoh session (a killed or hung process loses it
within one lease), the health message that its main loop still runs. The router is healthy when a client
session can open through it. Joins as a zenoh client of the router, so it adds no peer links to the
real-time mesh. Exit code 0 healthy, 1 not (the reason on stdout, which docker keeps in `docker inspect`).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import replace

from marble.messages import keys
from marble.runtime import BusConfig, Sample, open_bus
from marble.runtime.service import add_common_arguments, common_config_from_args


def check_router(bus_config: BusConfig) -> tuple[bool, str]:
    try:
        bus = open_bus(bus_config)
    except ConnectionError as exc:
        return False, f"router unreachable at {','.join(bus_config.connect)}: {exc}"
    try:
        routers = bus.routers()
    finally:
        bus.close()
    return bool(routers), f"router {'reached' if routers else 'NOT linked'} at {','.join(bus_config.connect)}"


def check_service(bus_config: BusConfig, robot: str, service: str, timeout_s: float) -> tuple[bool, str]:
    try:
        bus = open_bus(bus_config)
    except ConnectionError as exc:
        return False, f"bus unreachable ({exc}); cannot see {service}"
    alive = threading.Event()
    health = threading.Event()
    both = threading.Event()
    status: list[bytes] = []

    def on_alive(_key: str, is_alive: bool) -> None:
        if is_alive:
            alive.set()
        else:
            alive.clear()
        if alive.is_set() and health.is_set():
            both.set()

    def on_health(sample: Sample) -> None:
        status.append(sample.payload)
        health.set()
        if alive.is_set():
            both.set()

    try:
        subs = [
            bus.watch_liveliness(keys.alive(robot, service), on_alive),
            bus.subscribe(keys.health(robot, service), on_health),
        ]
        t0 = time.monotonic()
        both.wait(timeout_s)
        waited = time.monotonic() - t0
        for s in subs:
            s.close()
    finally:
        bus.close()
    if both.is_set():
        return True, f"{service} alive, health message after {waited:.2f} s"
    missing = [what for what, ev in (("liveliness token", alive), ("health message", health)) if not ev.is_set()]
    return False, f"{service}: no {' and no '.join(missing)} within {timeout_s:g} s (robot {robot})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="healthcheck.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("service", help="router, plant, axis0, axis1, axis2, supervisor, perception, dashboard")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait (default: %(default)s)")
    add_common_arguments(parser)
    args = parser.parse_args(argv)
    common = common_config_from_args(args)
    if not common.bus.connect:
        print("healthcheck: no router endpoint (set MARBLE_CONNECT or --connect)", flush=True)
        return 1
    # A client of the router: never a listener, whatever MARBLE_LISTEN / MARBLE_MODE say for the service.
    bus_config = replace(common.bus, mode="client", listen=())
    if args.service == "router":
        ok, reason = check_router(bus_config)
    else:
        ok, reason = check_service(bus_config, common.robot, args.service, args.timeout)
    print(reason, flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
