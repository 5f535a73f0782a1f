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
damping, gravity held) until it answers again.
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import msgspec
import numpy as np

from marble.core import arm as arm_model
from marble.core import scalar
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import Boundary, HotDecoder
from marble.messages.codec import encode
from marble.runtime.bus import Sample
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.plant.deadline import DeadlineMonitor

Clock = Literal["realtime", "lockstep"]
CATCH_UP_DEADLINE = 0.75  # behind schedule: a cycle closes this share of a period after its state went out


@dataclass(frozen=True, slots=True)
class PlantConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    arm: arm_model.ArmParams = field(default_factory=arm_model.ArmParams)
    rate_hz: float = 1000.0
    clock: Clock = "realtime"
    duration_s: float | None = None  # simulated seconds; None: until stopped
    q0: tuple[float, float, float] = (0.0, 0.3, 0.6)
    wall: tuple[tuple[float, float, float], float, float] | None = None  # (normal, offset_m, stiffness_n_per_m)
    noise_strength: float = 0.0  # white-noise end-point force strength S, N^2 s (isotropic)
    noise_seed: int = 0
    noise_direction: tuple[float, float, float] | None = None  # None: isotropic; else along this world direction
    brake_damping: tuple[float, float, float] = (8.0, 12.0, 60.0)  # N m s/rad, N m s/rad, N s/m
    reuse: int = 1  # periods a missing effort is reused before the axis is braked
    lockstep_timeout_s: float = 0.5  # lockstep: an axis silent this long is a miss
    warmup_timeout_s: float = 30.0  # wait this long for the first answer of every axis
    observe_rate_hz: float = 100.0  # decimated state for observers on marble/<robot>/observe


class EffortGather:
    """Bus callback that collects the efforts answering the current state (runs on bus threads)."""

    def __init__(self, monitor: DeadlineMonitor, boundary: Boundary | None = None) -> None:
        # the success path is one typed decode and a version compare; a bad effort (rare) goes through the
        # boundary, which says why, counts it and reports it on the error key
        self._fast = msgspec.msgpack.Decoder(T.AxisEffort).decode
        self._decoder = HotDecoder(boundary if boundary is not None else Boundary("plant"), T.AxisEffort)
        self._lock = threading.Lock()
        self._all = threading.Event()
        self._seq = -1
        self.tau: list[float | None] = [None, None, None]
        self.cmd_seq: list[int] = [-1, -1, -1]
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
            self.tau = [None, None, None]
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
        now = time.perf_counter()
        complete = False
        with self._lock:
            if e.seq == self._seq and self.tau[e.axis] is None:
                self.tau[e.axis] = e.tau
                self.cmd_seq[e.axis] = e.cmd_seq
                self.last_arrival = now
                if all(t is not None for t in self.tau):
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
    def __init__(self, config: PlantConfig, shell: ServiceShell) -> None:
        from marble.services.plant.model import ArmPlant, WallSpec  # exudyn lives there

        self.config = config
        self.shell = shell
        self.period_s = 1.0 / config.rate_hz
        wall = None
        if config.wall is not None:
            normal, offset, k = config.wall
            n = math.sqrt(sum(c * c for c in normal))
            if n == 0:
                raise ValueError("the wall normal must be a non-zero vector")
            unit = (normal[0] / n, normal[1] / n, normal[2] / n)
            wall = WallSpec(normal=unit, offset_m=offset, stiffness_n_per_m=k)
        self.plant = ArmPlant(config.arm, self.period_s, q0=config.q0, wall=wall)
        self.monitor = DeadlineMonitor(reuse=config.reuse)
        self.gather = EffortGather(self.monitor, shell.boundary)
        self.rng = np.random.default_rng(config.noise_seed)
        robot = shell.robot
        self._state_pub = shell.bus.publisher(keys.state(robot), realtime=True)
        self._observe_pub = shell.bus.publisher(keys.observe(robot))
        self._deadline_pub = shell.bus.publisher(keys.deadline(robot))
        self._sub = shell.bus.subscribe(keys.effort(robot, "*"), self.gather, realtime=True)
        self.last_tau = [0.0, 0.0, 0.0]
        self.cmd_seq = -1
        self.applied_tau = (0.0, 0.0, 0.0)
        self.f_ext = (0.0, 0.0, 0.0)
        self.finished = threading.Event()
        self.failed: BaseException | None = None
        self._cycle_lock = threading.RLock()  # one cycle closes once, whether by the last effort or the clock
        self._opening = False
        self._chain_next = False
        self._chain_ended = threading.Event()  # lockstep: the callbacks stopped chaining (done or stopping)
        self._open_k = -1
        self._t_pub = 0.0
        self.closed = 0  # cycles closed (= plant steps taken)
        self._stopping = False
        self._reports_every = 100
        self._observe_every = 10
        self._n_total: int | None = None
        self._noise_sigma = 0.0
        self.phase = "warming up"

    def _publish_state(self, seq: int, observe: bool = True) -> float:
        p = self.plant
        msg = T.PlantState(
            seq=seq,
            t_s=float(p.t_s),
            stamp_s=time.time(),
            q=tuple(p.q.tolist()),
            qd=tuple(p.qd.tolist()),
            x=tuple(p.x_ee.tolist()),
            v=tuple(p.v_ee.tolist()),
            f_contact=tuple(p.f_contact_world.tolist()),
            f_ext=self.f_ext,
            cmd_seq=self.cmd_seq,
            tau=self.applied_tau,
        )
        payload = encode(msg)
        t = time.perf_counter()
        self._state_pub.put(payload)
        if observe:
            self._observe_pub.put(payload)
        return t

    def warm_up(self, stop: threading.Event) -> bool:
        """Publish state 0 until every axis has answered it once (peer links take a moment to open)."""
        deadline = time.monotonic() + self.config.warmup_timeout_s
        self.gather.expect(0)
        while not stop.is_set() and time.monotonic() < deadline:
            self._publish_state(0)
            if self.gather.wait(0.05):
                return True
        return False

    def _apply(self, actions: list[str], arrived_tau: list[float | None]) -> list[float]:
        tau = []
        for i, action in enumerate(actions):
            if action == "effort":
                value = float(arrived_tau[i])  # type: ignore[arg-type]
                self.last_tau[i] = value
            elif action == "reuse":
                value = self.last_tau[i]
            else:  # brake: a damped stop that holds the arm's weight (the state is read only on this rare path)
                q = tuple(self.plant.q.tolist())
                qd_i = float(self.plant.qd[i])
                value = -self.config.brake_damping[i] * qd_i + scalar.gravity_effort(q, i, self.config.arm)
            tau.append(value if math.isfinite(value) else 0.0)
        return tau

    def run(self, stop: threading.Event) -> None:
        try:
            self._run(stop)
        except BaseException as exc:  # the process must not live on without its loop
            self.failed = exc
            traceback.print_exc()
            self.finished.set()

    def _open(self, k: int) -> None:
        """Publish state k and start gathering the efforts that answer it (caller holds the cycle lock)."""
        self.gather.expect(k)
        self._open_k = k
        self._t_pub = self._publish_state(k, observe=k % self._observe_every == 0)

    def _close(self, k: int) -> bool:
        """Apply what arrived for state k (fallbacks for the rest) and step; False if k is not open."""
        if self._open_k != k:
            return False
        cfg = self.config
        arrived, t_last = self.gather.take()
        complete = all(t is not None for t in arrived)
        latency = (t_last - self._t_pub) * 1e6 if complete else None
        actions = self.monitor.close_cycle([t is not None for t in arrived], latency)
        if not complete or self.gather.late_latencies:  # the rare path: no lock, no set, on a complete cycle
            for seq, late_us in self.gather.owe(k, self._t_pub, {i for i, t in enumerate(arrived) if t is None}):
                self.monitor.late_latency(seq, late_us)
        tau = self._apply(actions, arrived)
        # a fallback effort (reused or braked) is no command's: with one, no command is in force this period
        self.cmd_seq = min(self.gather.cmd_seq) if complete else -1
        if self._noise_sigma:  # white noise of strength S: a force held for one period has variance S / h
            if cfg.noise_direction is None:
                f = self.rng.normal(0.0, self._noise_sigma, 3)
                self.f_ext = (float(f[0]), float(f[1]), float(f[2]))
            else:
                a = float(self.rng.normal(0.0, self._noise_sigma))
                d = cfg.noise_direction
                self.f_ext = (a * d[0], a * d[1], a * d[2])
        self.plant.step(tau, self.f_ext)
        self.applied_tau = (tau[0], tau[1], tau[2])
        self._open_k = -1
        self.closed = k + 1
        if self.closed % self._reports_every == 0:
            self._deadline_pub.put(encode(self.monitor.report(time.time(), self.plant.t_s, cfg.rate_hz, cfg.clock)))
        return True

    def _lockstep_more(self) -> bool:
        return self.config.clock == "lockstep" and not self._stopping and (
            self._n_total is None or self.closed < self._n_total)

    def _open_chain(self, k: int) -> None:
        """Open state k; a bus that answers synchronously (the in-memory one) closes it inside the publish,
        and then the next state is opened here rather than recursively."""
        while True:
            self._chain_next = False
            self._opening = True
            try:
                self._open(k)
            finally:
                self._opening = False
            if not self._chain_next:
                return
            k = self.closed

    def _on_complete(self, k: int) -> None:
        """Last effort of state k arrived (bus thread): step now; in lockstep, publish the next state at once."""
        with self._cycle_lock:
            if not self._close(k):
                return
            if self._lockstep_more():
                if self._opening:  # re-entered from our own publish (synchronous bus)
                    self._chain_next = True
                else:
                    self._open_chain(self.closed)
                return
        if self.config.clock == "lockstep":
            self._chain_ended.set()  # once, at the end: the watch thread must not be woken every cycle

    def _run(self, stop: threading.Event) -> None:
        cfg, h = self.config, self.period_s
        if not self.warm_up(stop):
            self.phase = "warm-up timed out: running with brakes on silent axes"
        # the first deadline report (building it, and the first put on its key) took ~7 ms: pay that here, not
        # in the loop's 100th period
        self._deadline_pub.put(encode(self.monitor.report(time.time(), self.plant.t_s, cfg.rate_hz, cfg.clock)))
        self.phase = "running"
        self._reports_every = max(1, round(cfg.rate_hz / 10))
        self._observe_every = max(1, round(cfg.rate_hz / cfg.observe_rate_hz))
        self._n_total = None if cfg.duration_s is None else round(cfg.duration_s * cfg.rate_hz)
        self._noise_sigma = math.sqrt(cfg.noise_strength / h) if cfg.noise_strength > 0 else 0.0
        self.gather.on_complete = self._on_complete
        if cfg.clock == "lockstep":
            self._run_lockstep(stop)
        else:
            self._run_realtime(stop)
        self._stopping = True
        with self._cycle_lock:
            self.gather.on_complete = None
        self._deadline_pub.put(encode(self.monitor.report(time.time(), self.plant.t_s, cfg.rate_hz, cfg.clock)))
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
                    if self.closed == before and self._open_k >= 0 and self._close(self._open_k) and not self._done(
                        stop
                    ):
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
        return status, f"{self.phase}, {self.config.clock} clock at {self.config.rate_hz:g} Hz", figures

    def close(self) -> None:
        self._sub.close()


def main(config: PlantConfig) -> int:
    with ServiceShell(config.common, "plant") as shell:
        loop = PlantLoop(config, shell)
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
