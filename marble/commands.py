"""Service and tool subcommands of ``marble`` (up, status, ...), registered into the CLI."""

from __future__ import annotations

import argparse

from marble import cli


def cmd_up(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    from services.supervisor import main
    from services.supervisor.cli import config_from_args

    return main(config_from_args(args, embedded=True))


def register_up(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from services.supervisor.cli import add_supervisor_arguments

    up = sub.add_parser("up", help="start everything locally and run a scenario (the invader demo)",
                        description="Starts a zenoh router, the Exudyn plant, three axis workers, the perception "
                                    "stub and the supervisor as local processes, runs the scenario until Ctrl-C "
                                    "or --duration, and prints a summary.")
    add_supervisor_arguments(up, embedded=True)
    up.set_defaults(handler=cmd_up)


cli._EXTRA_COMMANDS.append(register_up)
