"""Plant service: the Exudyn arm stepped exactly one axis period at a time.

Writes ``marble/<robot>/state`` (PlantState, once per period), ``marble/<robot>/observe`` (every 10th state at
1 kHz, for observers), ``marble/<robot>/deadline`` (DeadlineReport,
~10 Hz), ``marble/<robot>/health/plant``; reads ``marble/<robot>/effort/*`` (AxisEffort). Liveliness token
``marble/<robot>/alive/plant``.

Per period k: publish state k, gather the three efforts that answer it, apply them for one period, step. The
last effort to arrive steps the plant right away (in the bus callback). Real time: the deadline is the next
tick, where a cycle still open is closed with fallbacks before the next state goes out. Behind schedule (the
plant itself stalled: its ticks wake late, *overruns*) it catches up, and each cycle still gets
``CATCH_UP_DEADLINE`` of a period from its state: the stall is counted once, as the plant's, instead of as a
missed cycle of every axis per tick of the catch-up (and the axes are not braked for it). Lockstep: the next
state goes out as soon as the step is done. A missing effort is reused once, then that axis is braked (joint
damping, gravity held) until it answers again: that rule, and the state a period hands on, are the pure step of
:mod:`marble.services.plant.cycle`; this module is the shell around it (bus, Exudyn plant, clock, threads).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import msgspec
import numpy as np

from marble.core import arm as arm_model
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import Boundary, HotDecoder
from marble.messages.codec import encode
from marble.robot import DEFAULT_MODEL, describe
from marble.robot.arm import arm_model as model_of
from marble.runtime.bus import Sample
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.plant.cycle import CycleParams, CycleState, close_cycle
from marble.services.plant.deadline import DeadlineMonitor

if TYPE_CHECKING:
    from marble.services.plant.model import ArmPlant

log = logging.getLogger(__name__)

Clock = Literal["realtime", "lockstep"]
CATCH_UP_DEADLINE = 0.75  # behind schedule: a cycle closes this share of a period after its state went out
STUCK_S = 1.0  # a running real-time plant whose cycle count stood still this long says it is degraded (not stepping)


@dataclass(frozen=True, slots=True)
class PlantConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    arm: arm_model.ArmParams = field(default_factory=arm_model.ArmParams)
    rate_hz: float = 1000.0
    clock: Clock = "realtime"
    duration_s: float | None = None  # simulated seconds; None: until stopped
    model: str = DEFAULT_MODEL  # a shipped model or a URDF path ("rrp": the paper's arm with ``arm``'s parameters)
    q0: tuple[float, ...] | None = None  # initial joints; None: the model's start pose (rrp: 0, 0.3, 0.6)
    wall: tuple[tuple[float, float, float], float, float] | None = None  # (normal, offset_m, stiffness_n_per_m)
    noise_strength: float = 0.0  # white-noise end-point force strength S, N^2 s (isotropic)
    noise_seed: int = 0
    noise_direction: tuple[float, float, float] | None = None  # None: isotropic; else along this world direction
    brake_damping: tuple[float, ...] | None = None  # per axis, N m s/rad or N s/m; None: the model's (rrp: 8, 12, 60)
    reuse: int = 1  # periods a missing effort is reused before the axis is braked
    lockstep_timeout_s: float = 0.5  # lockstep: an axis silent this long is a miss
    warmup_timeout_s: float = 30.0  # wait this long for the first answer of every axis
    observe_rate_hz: float = 100.0  # decimated state for observers on marble/<robot>/observe


RRP_BRAKE = (8.0, 12.0, 60.0)  # N m s/rad, N m s/rad, N s/m
BRAKE_S = 0.1  # another model's brake: b_i = this share of a second times the joint's effort limit ...
BRAKE_STEP = 0.5  # ... at most this share of m_i / h (a brake held for a period on a light joint must not ring)


def brake_defaults(plant: ArmPlant, period_s: float) -> tuple[float, ...]:
    """The brake damping per axis of the plant's model: the paper's arm's own, or for a chain ``b_i =
    min(BRAKE_S * effort_i, BRAKE_STEP * m_i / h)`` with ``m_i`` the joint's lightest effective inertia."""
    from marble.services.plant.model import lightest_inertias  # exudyn's module (it knows the plant's model)

    d = plant.description
    if d.name == DEFAULT_MODEL and d.n == 3:
        return RRP_BRAKE
    m = lightest_inertias(plant.rigid)
    return tuple(min(BRAKE_S * j.effort, BRAKE_STEP * float(m[i]) / period_s) for i, j in enumerate(d.joints))


class EffortGather:
    """Bus callback that collects the efforts answering the current state (runs on bus threads)."""

    def __init__(self, monitor: DeadlineMonitor, boundary: Boundary | None = None, axes: int = 3) -> None:
        # the success path is one typed decode and a version compare; a bad effort (rare) goes through the
        # boundary, which says why, counts it and reports it on the error key
        self._fast = msgspec.msgpack.Decoder(T.AxisEffort).decode
        self._boundary = boundary if boundary is not None else Boundary("plant")
        self._decoder = HotDecoder(self._boundary, T.AxisEffort)
        self.axes = axes
        self._lock = threading.Lock()
        self._all = threading.Event()
        self._seq = -1
        self._owed = axes  # efforts still to come for the current state
        self.tau: list[float | None] = [None] * axes
        self.cmd_seq: list[int] = [-1] * axes
        self.last_arrival = 0.0
        self.monitor = monitor
        self.rejected = 0
        self.on_complete: Callable[[int], None] | None = None  # called (outside the lock) with the seq
        # the last cycle closed incomplete: its seq, when its state went out, the axes still owed
        self._late_seq = -1
        self._late_t_pub = 0.0
        self._late_owed: set[int] = set()
        self.late_latencies: list[tuple[int, float]] = []  # (seq, us) of cycles completed after their deadline

    def expect(self, seq: int) -> None:
        with self._lock:
            self._seq = seq
            self._owed = self.axes
            self.tau = [None] * self.axes
            self._all.clear()

    def __call__(self, sample: Sample) -> None:
        try:
            e = self._fast(sample.payload)
        except Exception:
            e = None
        if e is None or e.version != T.VERSION:
            e = self._decoder.decode(sample.key, sample.payload, sample.encoding)
            if e is None:
                self.rejected += 1
                return
        if e.axis >= self.axes:  # the contract allows 16 axes; this robot has fewer
            self.rejected += 1
            self._boundary.reject(sample.key, f"effort for axis {e.axis}, but this robot has {self.axes} axes "
                                              f"(0 to {self.axes - 1}): is the worker started for another robot?",
                                  e.seq)
            return
        now = time.perf_counter()
        complete = False
        with self._lock:
            if e.seq == self._seq and self.tau[e.axis] is None:
                self.tau[e.axis] = e.tau
                self.cmd_seq[e.axis] = e.cmd_seq
                self.last_arrival = now
                self._owed -= 1
                if not self._owed:
                    self._all.set()
                    complete = True
            elif e.seq < self._seq:
                self.monitor.count_late(e.axis)
                if e.seq == self._late_seq and e.axis in self._late_owed:
                    self._late_owed.discard(e.axis)
                    if not self._late_owed:
                        self.late_latencies.append((e.seq, (now - self._late_t_pub) * 1e6))
        if complete and self.on_complete is not None:
            self.on_complete(e.seq)

    def wait(self, timeout_s: float) -> bool:
        return self._all.wait(max(0.0, timeout_s))

    def take(self) -> tuple[list[float | None], float]:
        with self._lock:
            return list(self.tau), self.last_arrival

    def owe(self, seq: int, t_pub: float, axes: set[int]) -> list[tuple[int, float]]:
        """Cycle ``seq`` closed without ``axes``: watch for them (a later incomplete cycle replaces it). Returns
        the late cycles completed since the last call."""
        with self._lock:
            if axes:
                self._late_seq, self._late_t_pub, self._late_owed = seq, t_pub, set(axes)
            done, self.late_latencies = self.late_latencies, []
            return done


class PlantLoop:
    """The plant's shell: the bus, the Exudyn arm, the clock and the threads around the pure step
    :func:`~marble.services.plant.cycle.close_cycle`, which holds the fallback rule and the state it carries.

    Cycle k: ``_open(k)`` publishes state k and starts gathering its efforts. ``_close(k)`` hands what arrived to
    ``close_cycle``, takes one plant step with the efforts it decided, and counts the period. A cycle closes exactly
    once, under ``_cycle_lock``, whichever of these comes first: the last effort (``_on_complete``, on a bus thread),
    the next tick (realtime), or the silence timeout (lockstep). ``_open_state`` is the state of the open cycle (None
    between close and open). It is set before the publish, because the publish itself may close the cycle.

    Lockstep chaining. In lockstep the callback that closes cycle k opens k+1 from the bus thread
    (``_open_chain``): the axes' answers are the clock. With zenoh the answers to state k+1 arrive on another thread
    and wait for the lock until the opener is done. A synchronous bus (the in-memory one: ``put`` runs every
    subscriber before it returns) answers *inside* the publish instead: publish state k, the axes answer, the last
    effort calls ``_on_complete(k)`` again on the same thread (the lock is re-entrant), and k is closed before
    ``put`` returns. If that call opened k+1 itself, every period would nest one call deeper (a RecursionError
    after ~1000 periods). So:

    - ``_opening`` is True while ``_open_chain`` publishes. A close that finds it set is such a re-entry: it steps
      the plant and leaves the next state to ``_open_chain``;
    - ``_open_chain`` sees, once the publish is back, that the cycle it opened is closed already (``closed > k``)
      and opens the next one in its loop: iteration, not recursion. (A ``_chain_next`` flag, set by the re-entered
      close, used to say the same thing; ``closed > k`` says it without one.)
    - ``_chain_ended`` is set once, when the callbacks stop chaining (the run is done, or stopping). It wakes the
      silence watch in ``_run_lockstep``, which otherwise only checks the cycle count every ``look`` seconds.
    """

    def __init__(self, config: PlantConfig, shell: ServiceShell) -> None:
        from marble.services.plant.model import ArmPlant, WallSpec  # exudyn lives there

        self.config = config
        self.period_s = h = 1.0 / config.rate_hz
        wall = None
        if config.wall is not None:
            normal, offset, k = config.wall
            n = math.sqrt(sum(c * c for c in normal))
            if n == 0:
                raise ValueError("the wall normal must be a non-zero vector")
            unit = (normal[0] / n, normal[1] / n, normal[2] / n)
            wall = WallSpec(normal=unit, offset_m=offset, stiffness_n_per_m=k)
        if config.model == DEFAULT_MODEL:
            self.plant = ArmPlant(config.arm, h, q0=config.q0, wall=wall)
        else:
            self.plant = ArmPlant(period_s=h, q0=config.q0, wall=wall, description=describe(config.model))
        self.kin = model_of(config.model, config.arm)
        n = self.kin.n
        brake = config.brake_damping or brake_defaults(self.plant, h)
        if len(brake) != n:
            raise ValueError(f"brake_damping has {len(brake)} numbers; {self.kin.name} has {n} axes")
        self.cycle = CycleState(n=n)
        self._params = CycleParams(brake_damping=tuple(brake), reuse=config.reuse, arm=self.kin)
        self.monitor = DeadlineMonitor(n_axes=n)
        self.gather = EffortGather(self.monitor, shell.boundary, axes=n)
        self.rng = np.random.default_rng(config.noise_seed)
        self.f_ext = (0.0, 0.0, 0.0)
        robot = shell.robot
        self._state_pub = shell.bus.publisher(keys.state(robot), realtime=True)
        self._observe_pub = shell.bus.publisher(keys.observe(robot))
        self._deadline_pub = shell.bus.publisher(keys.deadline(robot))
        self._sub = shell.bus.subscribe(keys.effort(robot, "*"), self.gather, realtime=True)
        # fixed for the run, worked out here so that the loop only reads them
        self._reports_every = max(1, round(config.rate_hz / 10))
        self._observe_every = max(1, round(config.rate_hz / config.observe_rate_hz))
        self._n_total = None if config.duration_s is None else round(config.duration_s * config.rate_hz)
        # white noise of strength S: a force held for one period has variance S / h
        self._noise_sigma = math.sqrt(config.noise_strength / h) if config.noise_strength > 0 else 0.0
        self._cycle_lock = threading.RLock()
        self._open_state: T.PlantState | None = None
        self._t_pub = 0.0  # perf_counter when the open cycle's state went out
        self._opening = False
        self._chain_ended = threading.Event()
        self._stopping = False
        self._seen_cycles, self._seen_at = -1, time.monotonic()  # status(): is the clock still stepping?
        self.closed = 0  # cycles closed (= plant steps taken)
        self.phase = "warming up"
        self.finished = threading.Event()
        self.failed: BaseException | None = None

    def _state_msg(self, seq: int) -> T.PlantState:
        p, c = self.plant, self.cycle
        return T.PlantState(
            seq=seq,
            t_s=float(p.t_s),
            stamp_s=time.time(),
            q=tuple(p.q.tolist()),
            qd=tuple(p.qd.tolist()),
            x=tuple(p.x_ee.tolist()),
            v=tuple(p.v_ee.tolist()),
            f_contact=tuple(p.f_contact_world.tolist()),
            f_ext=self.f_ext,
            cmd_seq=c.cmd_seq,
            tau=c.tau,
        )

    def _report(self) -> None:
        cfg = self.config
        self._deadline_pub.put(encode(self.monitor.report(time.time(), self.plant.t_s, cfg.rate_hz, cfg.clock)))

    def warm_up(self, stop: threading.Event) -> bool:
        """Publish state 0 until every axis has answered it once (peer links take a moment to open)."""
        deadline = time.monotonic() + self.config.warmup_timeout_s
        self.gather.expect(0)
        while not stop.is_set() and time.monotonic() < deadline:
            payload = encode(self._state_msg(0))
            self._state_pub.put(payload)
            self._observe_pub.put(payload)
            if self.gather.wait(0.05):
                return True
        return False

    def run(self, stop: threading.Event) -> None:
        try:
            self._run(stop)
        except BaseException as exc:  # the process must not live on without its loop
            self.failed = exc
            log.exception("the plant's loop failed")
            self.finished.set()

    def _open(self, k: int) -> None:
        """Publish state k and start gathering the efforts that answer it (caller holds the cycle lock)."""
        self.gather.expect(k)
        st = self._state_msg(k)
        payload = encode(st)
        self._open_state, self._t_pub = st, time.perf_counter()  # before the put, which may close the cycle
        self._state_pub.put(payload)
        if k % self._observe_every == 0:
            self._observe_pub.put(payload)

    def _close(self, k: int) -> bool:
        """Apply what arrived for state k (fallbacks for the rest) and step; False if k is not open."""
        st = self._open_state
        if st is None or st.seq != k:
            return False
        gather = self.gather
        arrived, t_last = gather.take()
        actions = close_cycle(self.cycle, arrived, gather.cmd_seq, st.q, st.qd, self._params)
        complete = None not in arrived
        self.monitor.count_cycle(actions, (t_last - self._t_pub) * 1e6 if complete else None)
        if not complete or gather.late_latencies:  # the rare path: no lock, no set, on a complete cycle
            for seq, late_us in gather.owe(k, self._t_pub, {i for i, t in enumerate(arrived) if t is None}):
                self.monitor.late_latency(seq, late_us)
        if self._noise_sigma:
            d = self.config.noise_direction
            if d is None:
                f = self.rng.normal(0.0, self._noise_sigma, 3)
                self.f_ext = (float(f[0]), float(f[1]), float(f[2]))
            else:
                a = float(self.rng.normal(0.0, self._noise_sigma))
                self.f_ext = (a * d[0], a * d[1], a * d[2])
        self.plant.step(self.cycle.tau, self.f_ext)
        self._open_state = None
        self.closed = k + 1
        if self.closed % self._reports_every == 0:
            self._report()
        return True

    def _lockstep_more(self) -> bool:
        return self.config.clock == "lockstep" and not self._stopping and (
            self._n_total is None or self.closed < self._n_total)

    def _open_chain(self, k: int) -> None:
        """Open state k, and the next one each time a synchronous bus closed it inside the publish (see the class
        docstring); caller holds the cycle lock."""
        while True:
            self._opening = True
            try:
                self._open(k)
            finally:
                self._opening = False
            if self.closed <= k or not self._lockstep_more():  # still open: its last effort will close it
                return
            k = self.closed

    def _on_complete(self, k: int) -> None:
        """Last effort of state k arrived (bus thread): step now; in lockstep, publish the next state at once."""
        with self._cycle_lock:
            if not self._close(k):
                return
            if self._lockstep_more():
                if not self._opening:  # else re-entered from our own publish: _open_chain opens the next
                    self._open_chain(self.closed)
                return
        if self.config.clock == "lockstep":
            self._chain_ended.set()  # once, at the end: the watch thread must not be woken every cycle

    def _run(self, stop: threading.Event) -> None:
        if not self.warm_up(stop):
            self.phase = "warm-up timed out: running with brakes on silent axes"
        # the first deadline report (building it, and the first put on its key) took ~7 ms: pay that here, not
        # in the loop's 100th period
        self._report()
        self.phase = "running"
        self.gather.on_complete = self._on_complete
        if self.config.clock == "lockstep":
            self._run_lockstep(stop)
        else:
            self._run_realtime(stop)
        self._stopping = True
        with self._cycle_lock:
            self.gather.on_complete = None
        self._report()
        self.phase = "finished"
        self.finished.set()

    def _done(self, stop: threading.Event) -> bool:
        return stop.is_set() or (self._n_total is not None and self.closed >= self._n_total)

    def _run_realtime(self, stop: threading.Event) -> None:
        """One wake per period: at tick k+1 a cycle still open is closed with fallbacks, then state k+1 goes out.
        Efforts that complete a cycle step the plant right in the bus callback, so they have the whole period."""
        h = self.period_s
        t0 = time.perf_counter()
        k = 0
        while True:
            tick = t0 + k * h
            pause = tick - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
            now = time.perf_counter()
            if now > tick + 0.5 * h and k > 0:  # behind: catching up, the open cycle's deadline is its state's
                self.monitor.count_overrun()
                self.gather.wait(self._t_pub + CATCH_UP_DEADLINE * h - now)
            with self._cycle_lock:
                if k > 0:
                    self._close(k - 1)  # no-op when the efforts already closed it
                if self._done(stop):
                    break
                self._open(k)
            k += 1

    def _run_lockstep(self, stop: threading.Event) -> None:
        """Callback-driven: each completed cycle publishes the next state; this thread only handles silence.

        It looks at the cycle count a few times per timeout instead of being woken by every cycle: a wake-up per
        cycle, and the GIL handed back and forth with the bus thread, cost ~5 % of lockstep's speed."""
        timeout = self.config.lockstep_timeout_s
        look = min(0.05, timeout / 4)
        with self._cycle_lock:
            self._open_chain(0)
        before, since = self.closed, time.monotonic()
        while not self._done(stop):
            self._chain_ended.wait(look)
            now = time.monotonic()
            if self.closed != before:
                before, since = self.closed, now
            elif now - since >= timeout and not self._done(stop):
                with self._cycle_lock:  # nobody answered in time: fallbacks, then the next state
                    st = self._open_state
                    if (self.closed == before and st is not None and self._close(st.seq)
                            and not self._done(stop)):
                        self._open_chain(self.closed)
                before, since = self.closed, time.monotonic()

    def status(self) -> tuple[T.Status, str, dict[str, float]]:
        m = self.monitor
        figures = {
            "cycles": float(m.cycles),
            "miss_rate": m.miss_rate,
            "t_s": self.plant.t_s,
            "brake": float(sum(m.brake)),
        }
        status: T.Status = "ok" if self.phase == "running" else "starting"
        if self.phase == "finished":
            status = "stopping"
        detail = f"{self.phase}, {self.config.clock} clock at {self.config.rate_hz:g} Hz"
        now = time.monotonic()
        if m.cycles != self._seen_cycles or self.phase != "running" or self.config.clock != "realtime":
            self._seen_cycles, self._seen_at = m.cycles, now  # (in lockstep it waits for the axes: not its fault)
        elif now - self._seen_at > STUCK_S:
            status = "degraded"
            detail = f"not stepping: still at cycle {m.cycles} after {now - self._seen_at:.1f} s; {detail}"
        return status, detail, figures

    def close(self) -> None:
        self._sub.close()


def main(config: PlantConfig) -> int:
    with ServiceShell(config.common, "plant") as shell:
        loop = PlantLoop(config, shell)
        shell.model, shell.axes = loop.kin.name, loop.kin.n
        thread = threading.Thread(target=loop.run, args=(shell.stop,), name="plant-loop", daemon=True)
        shell.announce(f"{config.clock} clock at {config.rate_hz:g} Hz")
        thread.start()

        def watch() -> None:
            loop.finished.wait()
            shell.stop.set()

        threading.Thread(target=watch, daemon=True).start()
        try:
            shell.run_until_stopped(loop.status)
        finally:
            shell.stop.set()
            thread.join(timeout=5.0)
            loop.close()
    return 1 if loop.failed is not None else 0
