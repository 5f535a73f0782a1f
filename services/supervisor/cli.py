"""Arguments of the supervisor, shared by ``marble up`` and ``python -m services.supervisor``."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
from pathlib import Path

from marble.messages.validate import Envelope, parse_envelope
from marble.runtime.service import add_common_arguments, common_config_from_args
from marble.scenarios import SCENARIOS
from services.supervisor import SupervisorConfig


def dashboard_available() -> bool:
    return importlib.util.find_spec("services.dashboard") is not None


def envelope_item(text: str) -> str:
    """One ``NAME=VALUE`` of ``--envelope``, checked on its own so argparse names the option in the error."""
    try:
        parse_envelope([text])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_supervisor_arguments(parser: argparse.ArgumentParser, *, embedded: bool) -> None:
    parser.add_argument(
        "--scenario",
        choices=sorted(SCENARIOS),
        default="invaders",
        help="targets and invaders to run (default: %(default)s); "
        + "; ".join(f"{s.name}: {s.description}" for s in SCENARIOS.values()),
    )
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="simulated seconds to run (default: until Ctrl-C)"
    )
    parser.add_argument("--until-done", action="store_true", help="stop once every target is reached")
    parser.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="axis rate (default: %(default)s)")
    parser.add_argument(
        "--clock",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="realtime: paced by the wall clock; lockstep: deterministic, as fast as possible",
    )
    parser.add_argument("--invaders", type=int, default=None, metavar="N", help="randomly moving invaders")
    parser.add_argument("--report", type=Path, default=None, metavar="PATH", help="write a JSON summary here")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    handed = " and hands it to every axis worker it spawns" if embedded else ""
    parser.add_argument(
        "--envelope",
        action="append",
        type=envelope_item,
        default=[],
        metavar="NAME=VALUE",
        help="a safety-envelope limit, e.g. max_speed_mps=1.5 (repeatable; the same names as "
        f"`python -m services.axis --envelope`): the supervisor checks its own commands against it{handed}. "
        f"NAME is one of {', '.join(f.name for f in dataclasses.fields(Envelope))}",
    )
    if embedded:
        parser.add_argument(
            "--router",
            default="tcp/127.0.0.1:7447",
            metavar="ENDPOINT",
            help="where the embedded router listens (default: %(default)s)",
        )
        parser.add_argument(
            "--log-dir",
            type=Path,
            default=Path("out/logs"),
            metavar="DIR",
            help="each service's output goes to DIR/<service>.log (default: %(default)s)",
        )
        parser.add_argument("--pin-rt", default=os.environ.get("MARBLE_PIN_RT", ""), metavar="CPUS",
                            help="pin the plant and the axis workers to these CPUs, e.g. 1 (default: no pinning)")
        parser.add_argument("--no-dashboard", action="store_true", help="do not start the Rerun dashboard")
        parser.add_argument("--rrd", type=Path, default=None, metavar="PATH",
                            help="also record the session to PATH (open later with `rerun PATH`)")
    add_common_arguments(parser, realtime=embedded)
    if embedded:  # the embedded system asks for SCHED_FIFO for the plant and the axes; it falls back without it
        parser.set_defaults(rt_priority=int(os.environ.get("MARBLE_RT_PRIORITY", "50")))


def config_from_args(args: argparse.Namespace, *, embedded: bool) -> SupervisorConfig:
    common = common_config_from_args(args)
    if embedded and not common.bus.connect:
        from dataclasses import replace

        common = replace(common, bus=replace(common.bus, connect=(args.router,)))
    return SupervisorConfig(
        common=common,
        scenario=args.scenario,
        spawn=embedded,
        rate_hz=args.rate,
        clock=args.clock,
        duration_s=args.duration,
        until_done=args.until_done,
        invaders=args.invaders,
        report_path=args.report,
        progress=not args.quiet,
        router_endpoint=getattr(args, "router", "tcp/127.0.0.1:7447"),
        log_dir=getattr(args, "log_dir", None),
        dashboard=embedded and dashboard_available() and not getattr(args, "no_dashboard", True),
        rrd_path=getattr(args, "rrd", None),
        rt_cpus=getattr(args, "pin_rt", ""),
        envelope=parse_envelope(args.envelope),
    )
