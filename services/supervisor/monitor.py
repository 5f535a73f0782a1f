"""What the supervisor watches, fed by bus callbacks: states, invaders, deadline reports, liveliness.

Bus callbacks only decode and update plain fields (cheap, no asyncio); the supervisor's loop reads them.
Run figures for the report (top speed against the energy bound, clearance, collisions) are accumulated at
the full state rate here.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict

import msgspec

from marble.messages import types as T
from marble.runtime.bus import Sample
from services.supervisor.policy import clearance

BOUND_TOLERANCE = 1.02  # discretisation (zero-order hold at the axis rate) and ~float noise


class Monitor:
    def __init__(self) -> None:
        self._state_dec = msgspec.msgpack.Decoder(T.PlantState)
        self._inv_dec = msgspec.msgpack.Decoder(T.Invaders)
        self._dl_dec = msgspec.msgpack.Decoder(T.DeadlineReport)
        self._lock = threading.Lock()
        self.state: T.PlantState | None = None
        self.invaders: T.Invaders | None = None
        self.deadline: T.DeadlineReport | None = None
        self.alive: dict[str, bool] = {}
        self.states = 0
        self.max_speed = 0.0
        self.min_clearance = math.inf
        self.collisions = 0
        self._in_collision = False
        self.bounds: OrderedDict[int, float] = OrderedDict()  # cmd seq -> a-priori speed bound
        self.max_bound = 0.0
        self.bound_violations = 0
        self.min_bound_margin = math.inf
        self.acked_cmd_seq = -1
        self.ack_seen: set[int] = set()

    def add_bound(self, seq: int, bound: float) -> None:
        with self._lock:
            self.bounds[seq] = bound
            while len(self.bounds) > 2000:
                self.bounds.popitem(last=False)
        self.max_bound = max(self.max_bound, bound)

    def on_state(self, sample: Sample) -> None:
        try:
            st = self._state_dec.decode(sample.payload)
        except msgspec.MsgspecError:
            return
        self.state = st
        self.states += 1
        speed = math.sqrt(st.v[0] ** 2 + st.v[1] ** 2 + st.v[2] ** 2)
        self.max_speed = max(self.max_speed, speed)
        if st.cmd_seq != self.acked_cmd_seq:
            self.acked_cmd_seq = st.cmd_seq
            self.ack_seen.add(st.cmd_seq)
        with self._lock:
            bound = self.bounds.get(st.cmd_seq)
        if bound is not None:
            self.min_bound_margin = min(self.min_bound_margin, bound - speed)
            if speed > bound * BOUND_TOLERANCE:
                self.bound_violations += 1
        inv = self.invaders
        if inv is not None and inv.invaders:
            c = clearance(st.x, inv.invaders, st.t_s - inv.t_s)
            self.min_clearance = min(self.min_clearance, c)
            hit = c < 0.0
            if hit and not self._in_collision:
                self.collisions += 1
            self._in_collision = hit

    def on_invaders(self, sample: Sample) -> None:
        try:
            self.invaders = self._inv_dec.decode(sample.payload)
        except msgspec.MsgspecError:
            return

    def on_deadline(self, sample: Sample) -> None:
        try:
            self.deadline = self._dl_dec.decode(sample.payload)
        except msgspec.MsgspecError:
            return

    def on_liveliness(self, key: str, alive: bool) -> None:
        self.alive[key.rsplit("/", 1)[-1]] = alive
