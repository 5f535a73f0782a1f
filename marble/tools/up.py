"""``marble up``: start everything locally (router, plant, axis workers, perception, dashboard) under the
supervisor, and run a scenario until Ctrl-C or ``--duration``."""

from __future__ import annotations

import argparse


def cmd_up(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    from marble.services.supervisor import main
    from marble.services.supervisor.cli import config_from_args

    return main(config_from_args(args, embedded=True))


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    from marble.services.supervisor.cli import add_supervisor_arguments

    up = sub.add_parser(
        "up",
        help="start everything locally and run a scenario (the invader demo)",
        description="Starts a zenoh router, the Exudyn plant, three axis workers, the perception "
        "stub and the supervisor as local processes, runs the scenario until Ctrl-C "
        "or --duration, and prints a summary.",
    )
    add_supervisor_arguments(up, embedded=True)
    up.set_defaults(handler=cmd_up)
