"""Service and tool subcommands of ``marble`` (up, status, send, echo, ...), registered into the CLI."""

from __future__ import annotations
