"""Service and tool subcommands of ``marble`` (up, status, ...), registered into the CLI."""

from __future__ import annotations

import argparse

from marble import cli


def cmd_up(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    from services.supervisor import main
    from services.supervisor.cli import config_from_args

    return main(config_from_args(args, embedded=True))


def register_up(sub: argparse._SubParsersAction) -> None:
    from services.supervisor.cli import add_supervisor_arguments

    up = sub.add_parser(
        "up",
        help="start everything locally and run a scenario (the invader demo)",
        description="Starts a zenoh router, the Exudyn plant, three axis workers, the perception "
        "stub and the supervisor as local processes, runs the scenario until Ctrl-C "
        "or --duration, and prints a summary.",
    )
    add_supervisor_arguments(up, embedded=True)
    up.set_defaults(handler=cmd_up)


cli._EXTRA_COMMANDS.append(register_up)


def register_status(sub: argparse._SubParsersAction) -> None:
    from marble.runtime.config import add_bus_arguments

    st = sub.add_parser(
        "status",
        help="show the live services of a robot and their deadline figures",
        description="Joins the bus (as a client of the router by default), listens for --wait "
        "seconds and prints liveliness, health and deadline figures. Exit code 1 if "
        "no service is alive.",
    )
    st.add_argument("--robot", default="arm1", help="robot name (default: %(default)s)")
    st.add_argument("--wait", type=float, default=1.5, help="seconds to listen (default: %(default)s)")
    st.add_argument("--json", action="store_true", help="print JSON")
    add_bus_arguments(st)
    st.set_defaults(mode="client")
    st.set_defaults(handler=_status)


def _status(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from marble.status import cmd_status

    if not args.connect:
        args.connect = ("tcp/127.0.0.1:7447",)
    return cmd_status(args, parser)


cli._EXTRA_COMMANDS.append(register_status)


# Subcommands of other features live in their own modules, each with ``register(sub)``.
def _register_feature_modules() -> None:
    import importlib
    import importlib.util

    for name in ("cmd_figures", "cmd_wire", "cmd_soak", "cmd_experiment"):
        module = f"marble.{name}"
        if importlib.util.find_spec(module) is not None:
            cli._EXTRA_COMMANDS.append(importlib.import_module(module).register)


_register_feature_modules()
