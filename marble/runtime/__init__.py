"""marble's runtime: the bus seam (`Bus`, `Sample`, buffers), its in-memory and zenoh implementations,
bus configuration, and the bridge into asyncio.

zenoh is imported only by `marble.runtime.zenoh_bus`, and only when `open_bus` is first called, so pure
code and tests on `MemoryBus` never load it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from marble.messages.codec import JSON, MSGPACK
from marble.runtime.bridge import AsyncSubscription, wait_liveliness
from marble.runtime.bus import (
    BoundedQueue,
    Bus,
    BusClosedError,
    Latest,
    Publisher,
    Sample,
    Subscription,
)
from marble.runtime.config import BusConfig, add_bus_arguments, bus_config_from_args
from marble.runtime.memory import MemoryBus, MemoryNetwork, key_expr_matches

if TYPE_CHECKING:
    from marble.runtime.zenoh_bus import open_bus

__all__ = [
    "JSON",
    "MSGPACK",
    "AsyncSubscription",
    "BoundedQueue",
    "Bus",
    "BusClosedError",
    "BusConfig",
    "Latest",
    "MemoryBus",
    "MemoryNetwork",
    "Publisher",
    "Sample",
    "Subscription",
    "add_bus_arguments",
    "bus_config_from_args",
    "key_expr_matches",
    "open_bus",
    "wait_liveliness",
]


def __getattr__(name: str) -> object:
    """``open_bus`` (defined in `marble.runtime.zenoh_bus`) is imported on first use, with zenoh."""
    if name == "open_bus":
        from marble.runtime.zenoh_bus import open_bus

        return open_bus
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
