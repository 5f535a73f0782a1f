"""Arguments of the supervisor, shared by ``marble up`` and ``python -m marble.services.supervisor``."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
from pathlib import Path

from marble.messages import keys
from marble.messages.validate import Envelope, parse_envelope
from marble.robot import DEFAULT_MODEL, MODELS, describe
from marble.runtime.config import DEFAULT_ROUTER_ENDPOINT, DEFAULT_TLS_ROUTER_ENDPOINT, BusConfig, not_listening
from marble.runtime.service import add_common_arguments, common_config_from_args
from marble.scenarios import SCENARIOS
from marble.services.supervisor import SupervisorConfig
from marble.services.supervisor.identity import DASHBOARD_ROLE, SERVICE_ROLES, missing_tls_files, tls_files
from marble.services.supervisor.policy import PolicyParams


def dashboard_available() -> bool:
    return importlib.util.find_spec("marble.services.dashboard") is not None


def envelope_item(text: str) -> str:
    """One ``NAME=VALUE`` of ``--envelope``, checked on its own so argparse names the option in the error."""
    try:
        parse_envelope([text])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def rate_arg(text: str) -> float | str:
    """``--rate``: a number of Hz > 0, or ``auto`` (marble up measures the machine and picks)."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a rate in Hz or 'auto', got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a rate > 0 Hz, got {text!r}")
    return value


def axes_per_worker_arg(text: str) -> int:
    """``--axes-per-worker``: a whole number of axes >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of axes >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of axes >= 1, got {text!r}")
    return value


def add_supervisor_arguments(parser: argparse.ArgumentParser, *, embedded: bool) -> None:
    parser.add_argument(
        "--scenario",
        choices=sorted(SCENARIOS),
        default="invaders",
        help="targets and invaders to run (default: %(default)s); "
        + "; ".join(f"{s.name}: {s.description}" for s in SCENARIOS.values()),
    )
    parser.add_argument("--model", default=os.environ.get("MARBLE_MODEL", DEFAULT_MODEL), metavar="NAME|URDF",
                        help=f"the robot: {', '.join(MODELS)} (shipped) or a URDF file of one serial chain "
                             "(`marble model FILE` shows what marble reads from it) (default: $MARBLE_MODEL or "
                             "%(default)s)")
    parser.add_argument(
        "--duration", type=float, default=None, metavar="S", help="simulated seconds to run (default: until Ctrl-C)"
    )
    parser.add_argument("--until-done", action="store_true", help="stop once every target is reached")
    if embedded:
        parser.add_argument("--rate", type=rate_arg, default=1000.0, metavar="HZ|auto",
                            help="axis rate (default: %(default)s); auto: measure this machine first (as marble "
                            "doctor does, ~10 s) and run at the highest rate it holds")
    else:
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
        f"`python -m marble.services.axis --envelope`): the supervisor checks its own commands against it{handed}. "
        f"NAME is one of {', '.join(f.name for f in dataclasses.fields(Envelope))}",
    )
    if embedded:
        parser.add_argument(
            "--router",
            default=None,
            metavar="ENDPOINT",
            help=f"where the embedded router listens (default: {DEFAULT_ROUTER_ENDPOINT}, with --tls-dir "
            f"{DEFAULT_TLS_ROUTER_ENDPOINT})",
        )
        parser.add_argument(
            "--no-router",
            action="store_true",
            help="start no router: every service connects to the one already listening at --router, e.g. another "
            "robot's `marble up` (several robots on one zenoh network) or `python -m marble.services.router`. "
            "It is not "
            "restarted from here",
        )
        parser.add_argument(
            "--tls-dir",
            type=Path,
            default=os.environ.get("MARBLE_TLS_DIR") or None,
            metavar="DIR",
            help="access control: every child (and the supervisor) connects with the certificate of its role from "
            "DIR: ca.pem and <role>.pem/<role>.key for " + ", ".join((*SERVICE_ROLES, DASHBOARD_ROLE))
            + f", as made by `deploy/zenoh/tls/make-certs.sh DIR {' '.join((*SERVICE_ROLES, DASHBOARD_ROLE))}`; "
            "add --zenoh-config deploy/zenoh/acl/acl.json5 so that every node enforces the roles "
            "(--zenoh-config goes to every child). Replaces --tls-ca/--tls-cert/--tls-key/--user, which secure "
            "one service only (default: $MARBLE_TLS_DIR)",
        )
        parser.add_argument(
            "--log-dir",
            type=Path,
            default=None,
            metavar="DIR",
            help=f"each service's output goes to DIR/<service>.log (default: out/logs for the robot "
            f"{keys.DEFAULT_ROBOT}, out/logs-<robot> for any other: robots side by side keep their logs apart)",
        )
        parser.add_argument("--pin-rt", default=os.environ.get("MARBLE_PIN_RT", ""), metavar="CPUS",
                            help="pin the plant and the axis workers to these CPUs, e.g. 1 (default: no pinning)")
        parser.add_argument("--axes-per-worker", type=axes_per_worker_arg, default=1, metavar="G",
                            help="run G consecutive axes in each axis process, for a machine with fewer cores than "
                            "axes (each axis still computes its own effort and answers the plant on its own key; "
                            "a process is restarted as a unit) (default: %(default)s, one process per axis as in "
                            "the paper)")
        parser.add_argument("--no-dashboard", action="store_true", help="do not start the Rerun dashboard")
        parser.add_argument("--rrd", type=Path, default=None, metavar="PATH",
                            help="also record the session to PATH (open later with `rerun PATH`)")
    add_common_arguments(parser, realtime=embedded)
    if embedded:  # the embedded system asks for SCHED_FIFO for the plant and the axes; it falls back without it
        parser.set_defaults(rt_priority=int(os.environ.get("MARBLE_RT_PRIORITY", "50")))
        helps = {
            "rt_priority": "real-time tuning of the loop: in real time, SCHED_FIFO at this priority for the axes "
                           "and one above for the plant (needs root or CAP_SYS_NICE; falls back to normal "
                           "scheduling); in both clocks the plant and the axes hold the CPU wake-up latency at 0 us. "
                           "Never SCHED_FIFO in lockstep. 0 turns all of it off (default: $MARBLE_RT_PRIORITY or 50)",
            "fast_wake": "the plant and the axes hold the CPU wake-up latency at 0 us even with --rt-priority 0 "
                         "(default: $MARBLE_FAST_WAKE)",
            "cpus": argparse.SUPPRESS,  # marble up pins the loop with --pin-rt
        }
        for action in parser._actions:
            if action.dest in helps:
                action.help = helps[action.dest]


def _embedded_bus(bus: BusConfig, router: str | None, tls_dir: Path | None, dashboard: bool) -> tuple[BusConfig, str]:
    """The supervisor's own bus in ``marble up`` and the router's endpoint; ValueError names a bad option."""
    if bus.tls or bus.user is not None or bus.users_file is not None:
        raise ValueError("--tls-ca/--tls-cert/--tls-key, --user/--password-file and --users-file (or their MARBLE_* "
                         "variables) would secure the supervisor's own session only, not the services it starts: "
                         "give --tls-dir DIR with one certificate per role instead")
    if router is None:
        router = DEFAULT_TLS_ROUTER_ENDPOINT if tls_dir is not None else DEFAULT_ROUTER_ENDPOINT
    if tls_dir is None:
        return dataclasses.replace(bus, connect=bus.connect or (router,)), router
    roles = (*SERVICE_ROLES, *((DASHBOARD_ROLE,) if dashboard else ()))
    missing = missing_tls_files(tls_dir, roles)
    if missing:
        raise ValueError(f"--tls-dir {tls_dir}: missing {', '.join(map(str, missing))}; make them with "
                         f"deploy/zenoh/tls/make-certs.sh {tls_dir} {' '.join(roles)}")
    if not router.startswith("tls/"):
        raise ValueError(f"--router {router}: with --tls-dir every link is TLS; give a tls/ endpoint, e.g. "
                         f"{DEFAULT_TLS_ROUTER_ENDPOINT}")
    ca, cert, key = (str(f) for f in tls_files(tls_dir, "supervisor"))
    return dataclasses.replace(bus, connect=bus.connect or (router,), tls_ca=ca, tls_cert=cert, tls_key=key), router


def check_router_listening(endpoint: str, timeout_s: float = 2.0) -> None:
    """``--no-router``: a TCP (or TLS) connection to the router's endpoint must open, or ValueError says what to do.
    Without this the services would open their sessions and wait for a router that never comes."""
    reason = not_listening(endpoint, timeout_s)
    if reason is not None:
        raise ValueError(f"--no-router: no router is listening at {endpoint} ({reason}); start one there "
                         f"(another `marble up --router {endpoint}`, or `python -m marble.services.router --listen "
                         f"{endpoint}`), or drop --no-router to start one with this system")


def default_log_dir(robot: str) -> Path:
    """Where ``marble up`` writes its services' logs by default: ``out/logs``, or ``out/logs-<robot>`` for any
    robot but the default one (two robots side by side wrote into one folder, each service's log twice)."""
    return Path("out/logs") if robot == keys.DEFAULT_ROBOT else Path(f"out/logs-{robot}")


def check_router_port_free(endpoint: str) -> None:
    """``marble up`` starts its own router at ``endpoint``: something that already listens there (another robot's
    ``marble up``, a router, a compose project) would make it fail; ValueError says so and what to do."""
    if not_listening(endpoint, 0.5) is None:
        raise ValueError(f"something already listens at {endpoint} (another `marble up`, a router or a compose "
                         f"project): share that router (--no-router --router {endpoint}, each robot with its own "
                         "--robot name), or start this system's own router elsewhere (--router tcp/127.0.0.1:PORT)")


def config_from_args(args: argparse.Namespace, *, embedded: bool) -> SupervisorConfig:
    common = common_config_from_args(args)
    dashboard = embedded and dashboard_available() and not getattr(args, "no_dashboard", True)
    tls_dir: Path | None = getattr(args, "tls_dir", None)
    per_worker: int = getattr(args, "axes_per_worker", 1)
    if per_worker > 1 and tls_dir is not None:
        raise ValueError(f"--axes-per-worker {per_worker} with --tls-dir: a process connects with one certificate, "
                         "and the ACL lets each axis's role publish only that axis's keys; run one axis per worker "
                         "(--axes-per-worker 1) on a secured bus")
    router = DEFAULT_ROUTER_ENDPOINT
    if embedded:
        bus, router = _embedded_bus(common.bus, args.router, tls_dir, dashboard)
        common = dataclasses.replace(common, bus=bus)
        if args.no_router:
            check_router_listening(router)
        else:
            check_router_port_free(router)
    describe(args.model)  # a description marble cannot drive: exit 2 naming the file, the joint and the fix
    return SupervisorConfig(
        common=common,
        policy=PolicyParams(model=args.model),
        scenario=args.scenario,
        spawn=embedded,
        start_router=embedded and not getattr(args, "no_router", False),
        rate_hz=float(args.rate),
        floor_miss=getattr(args, "floor_miss", None),
        clock=args.clock,
        duration_s=args.duration,
        until_done=args.until_done,
        invaders=args.invaders,
        report_path=args.report,
        progress=not args.quiet,
        router_endpoint=router,
        log_dir=default_log_dir(common.robot) if embedded and args.log_dir is None else getattr(args, "log_dir", None),
        dashboard=dashboard,
        tls_dir=tls_dir,
        rrd_path=getattr(args, "rrd", None),
        rt_cpus=getattr(args, "pin_rt", ""),
        envelope=parse_envelope(args.envelope),
        axes_per_worker=per_worker,
    )
