"""``marble schemas generate|check``: regenerate or check ``schemas/`` from the message definitions."""

from __future__ import annotations

import argparse


def cmd_schemas(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    from marble.messages import generate

    return generate.main(["--check"] if args.action == "check" else [])


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    sch = sub.add_parser("schemas", help="generate or check schemas/ from the message definitions")
    sch.add_argument("action", choices=("generate", "check"))
    sch.set_defaults(handler=cmd_schemas)
