"""Part III in the running loop: the optimal impedance and contact, measured in the Exudyn plant.

**Optimal impedance** (``marble experiment optimal``). One axis of the arm, mass ``m``, is held by a commanded
spring-damper ``k, b`` against a white-noise end-point force of strength ``S`` (``E[F(t)F(t+s)] = S delta(s)``).
The axis is the radial one at ``q0 = (0, 0, R)`` (azimuth 0, elevation 0): there the end-point inertia is
diagonal, its radial eigen-axis is world ``x`` and its eigen-mass is the slide mass, which the plant and the axis
workers take from ``--slide-mass`` so that ``m`` is whatever the experiment asks for. Over each run we measure
the radial deviation ``X``, velocity ``V``, the interface force ``F = k X + b V`` and the cost rate
``J = <(F/Ftol)^2 + (X/Xtol)^2>``. Theory (:mod:`marble.core.impedance`): ``E[X^2] = S/(2bk)``,
``E[V^2] = S/(2bm)``, ``J`` is least at ``k = Ftol/Xtol``, ``b = sqrt(2 k m)``.

* A grid of ``(k, b)`` log-spaced around the predicted optimum; every point is a fresh plant run with the
  **same noise seed** (common random numbers: the noise is the same sequence at every point, so the cost
  *differences* that decide the argmin are far less noisy than the costs themselves). Every point measures the
  cost over the same window (``settle .. settle + duration``).
* Statistics of a variance estimate: for a stationary Gaussian process sampled over ``T`` the relative
  standard error of the sample variance is ``sqrt(4 I / T)``, ``I = int_0^inf rho(s)^2 ds`` (``rho`` the
  autocorrelation; :func:`correlation_integrals`, exact from the Lyapunov solution). At the optimum
  (``zeta = 1/sqrt(2)``) ``I_x = 3/(4 zeta w)``, ``I_v = 1/(4 zeta w)``. The run at the predicted optimum is as
  long as a sound 10 % test needs: ``3 sigma + |sampled-loop bias| <= 10 %`` (:func:`needed_duration`; the
  bias is the exact difference between the 1 kHz sampled loop and the continuous formula,
  :func:`sampled_covariance`).
  Other points report their variances with their own standard error (their runs are too short for a 10 %
  test: an overdamped corner's correlation time is seconds).
* The realisation, at every point: ``X(t)`` is compared sample by sample with the response of the ideal 1 kHz
  sampled mass-spring-damper to the *recorded* disturbance (:func:`twin_error`). This has no sampling error:
  it shows that the loop is that system, so what separates a measured variance from ``S/(2bk)`` is the
  finite run, whose size the standard error states.

**Contact** (``marble experiment contact``, :func:`run_contact`): a wall ``x = wall_x`` (solid beyond), the
virtual position 1 cm into it with stiffness ``k``; the steady interface force is that of two springs in
series, ``k d k_w / (k + k_w)`` (``-> k d`` for a rigid wall), it stays while the virtual position slides along
the wall, and it falls with ``k`` (an unyielding environment has a low admittance: ``Z = p Y`` is small).

The loop harness (:class:`Loop`) starts the router and three axis workers as processes on a free port, and a
plant per run (lockstep clock: repeatable and as fast as the machine allows); this process joins the bus,
publishes the impedance commands (re-sent within their time-to-live) and records ``marble/<robot>/state`` at
the full rate.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from marble.core import arm as arm_model
from marble.core import impedance
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.messages.validate import Envelope

Arr = NDArray[np.float64]
ROOT = Path(__file__).resolve().parents[1]

# --- statistics of the sampled loop (pure) ------------------------------------------------------------------


def sampled_covariance(mass: float, k: float, b: float, noise: float, period_s: float) -> Arr:
    """Stationary covariance of ``(X, V)`` at the sampling instants of the real loop.

    Per period ``h`` the effort ``-k X_n - b V_n`` (computed from the state at ``t_n``) and the disturbance
    (variance ``S/h``) are held constant: ``z_{n+1} = A z_n + G w_n`` with the exact double-integrator step.
    Tends to ``diag(S/(2bk), S/(2bm))`` as ``h -> 0``; the difference is the bias of a 1 kHz loop.
    """
    h = period_s
    g = np.array([h * h / (2.0 * mass), h / mass])
    a = np.array([[1.0, h], [0.0, 1.0]]) - np.outer(g, [k, b])
    q = np.outer(g, g) * noise / h
    return np.asarray(np.linalg.solve(np.eye(4) - np.kron(a, a), q.reshape(-1)).reshape(2, 2), dtype=np.float64)


def correlation_integrals(mass: float, k: float, b: float) -> tuple[float, float]:
    """``I = int_0^inf rho(s)^2 ds`` (s) for ``X`` and for ``V`` of the continuous process.

    ``rho_j(s) = e_j' exp(A s) P e_j / P_jj``, so ``rho_j^2`` is ``(e_j x e_j)' exp((A (+) A) s) (p_j x p_j)``
    with the Kronecker sum ``A (+) A``: the integral is one linear solve.
    """
    a = np.array([[0.0, 1.0], [-k / mass, -b / mass]])
    p = impedance.steady_state_covariance(mass, k, b, 1.0)
    eye = np.eye(2)
    ksum = np.kron(a, eye) + np.kron(eye, a)
    out = []
    for j in range(2):
        e, pj = eye[j], p[:, j]
        out.append(float(-np.kron(e, e) @ np.linalg.solve(ksum, np.kron(pj, pj))) / p[j, j] ** 2)
    return out[0], out[1]


def variance_rel_std(mass: float, k: float, b: float, duration_s: float) -> tuple[float, float]:
    """Relative standard error of the sample variances of ``X`` and ``V`` over ``duration_s``: ``sqrt(4 I/T)``."""
    ix, iv = correlation_integrals(mass, k, b)
    return math.sqrt(4.0 * ix / duration_s), math.sqrt(4.0 * iv / duration_s)


def loop_bias(mass: float, k: float, b: float, period_s: float) -> tuple[float, float]:
    """``sampled / continuous - 1`` for the variances of ``X`` and ``V``."""
    p = sampled_covariance(mass, k, b, 1.0, period_s)
    return p[0, 0] * 2.0 * b * k - 1.0, p[1, 1] * 2.0 * b * mass - 1.0


def needed_duration(mass: float, k: float, b: float, period_s: float, tol: float = 0.10,
                    sigmas: float = 3.0) -> float:
    """Shortest run in which ``sigmas`` standard errors plus the sampled-loop bias fit within ``tol``, for both
    variances (``inf`` if the bias alone exceeds ``tol``)."""
    need = 0.0
    for integral, bias in zip(correlation_integrals(mass, k, b), loop_bias(mass, k, b, period_s), strict=True):
        room = (tol - abs(bias)) / sigmas
        if room <= 0:
            return math.inf
        need = max(need, 4.0 * integral / room**2)
    return need


def linear_response(w: Arr, mass: float, k: float, b: float, period_s: float,
                    z0: tuple[float, float] = (0.0, 0.0)) -> Arr:
    """``(X, V)`` of the ideal sampled loop driven by the force sequence ``w`` (``w[n]`` held over period n):
    the same recursion as :func:`sampled_covariance`, for one realisation. Row ``n`` is the state at ``t_n``."""
    h = period_s
    g0, g1 = h * h / (2.0 * mass), h / mass
    a00, a01, a10, a11 = 1.0 - g0 * k, h - g0 * b, -g1 * k, 1.0 - g1 * b
    x, v = float(z0[0]), float(z0[1])
    out = [(x, v)]
    for f in np.asarray(w, dtype=float).tolist():  # plain floats: ~10x faster than 2x2 numpy products
        x, v = a00 * x + a01 * v + g0 * f, a10 * x + a11 * v + g1 * f
        out.append((x, v))
    return np.array(out)


def grid_axis(centre: float, span: float, n: int) -> Arr:
    """``n`` values log-spaced from ``centre/span`` to ``centre*span`` (just ``centre`` for ``n = 1``)."""
    if n == 1:
        return np.array([centre])
    return np.asarray(centre * span ** np.linspace(-1.0, 1.0, n), dtype=np.float64)


def nearest_cells(n: int) -> set[int]:
    """Grid indices nearest the centre: the predicted optimum's cell(s) (one for odd ``n``, two for even)."""
    return {n // 2} if n % 2 else {n // 2 - 1, n // 2}


# --- traces from the loop -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trace:
    """What the plant published, one row per period, ordered by ``seq`` (duplicates of warm-up removed)."""

    seq: NDArray[np.int64]
    t_s: Arr
    x: Arr  # (n, 3) m
    v: Arr  # (n, 3) m/s
    f_contact: Arr  # (n, 3) N
    f_ext: Arr  # (n, 3) N, applied over the period before this state
    cmd_seq: NDArray[np.int64]
    missing: int  # periods between the first and the last received state that never arrived here

    def window(self, t0: float, t1: float = math.inf) -> Trace:
        m = (self.t_s >= t0) & (self.t_s < t1)
        return replace(self, seq=self.seq[m], t_s=self.t_s[m], x=self.x[m], v=self.v[m],
                       f_contact=self.f_contact[m], f_ext=self.f_ext[m], cmd_seq=self.cmd_seq[m])


_STATE = msgspec.msgpack.Decoder(T.PlantState)


class StateRecorder:
    """Subscription callback for ``marble/<robot>/state``: keeps the raw payloads (cheap on the bus thread) and
    turns them into arrays when :meth:`drain` is called from the owner's thread."""

    def __init__(self) -> None:
        self._raw: deque[bytes] = deque()  # append / popleft are atomic: no lock on the hot path
        self._chunks: list[Arr] = []
        self._last: bytes | None = None

    def __call__(self, sample: Any) -> None:
        self._raw.append(sample.payload)
        self._last = sample.payload

    def drain(self) -> None:
        rows = []
        raw = self._raw
        while raw:
            s = _STATE.decode(raw.popleft())
            rows.append((s.seq, s.t_s, *s.x, *s.v, *s.f_contact, *s.f_ext, s.cmd_seq))
        if rows:
            self._chunks.append(np.array(rows, dtype=float))

    def latest(self) -> T.PlantState | None:
        last = self._last
        return None if last is None else _STATE.decode(last)

    def reset(self) -> None:
        self._raw.clear()
        self._chunks, self._last = [], None

    def trace(self) -> Trace:
        self.drain()
        if not self._chunks:
            raise RuntimeError("no plant state was received")
        a = np.concatenate(self._chunks)
        _, last = np.unique(a[::-1, 0], return_index=True)  # keep the last copy of each seq (warm-up repeats 0)
        a = a[::-1][last]
        seq = a[:, 0].astype(np.int64)
        return Trace(seq=seq, t_s=a[:, 1], x=a[:, 2:5], v=a[:, 5:8], f_contact=a[:, 8:11], f_ext=a[:, 11:14],
                     cmd_seq=a[:, 14].astype(np.int64), missing=int(seq[-1] - seq[0] + 1 - len(seq)))


# --- the loop harness ---------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _mat(a: Arr) -> T.Mat3:
    return tuple(tuple(float(v) for v in row) for row in a)  # type: ignore[return-value]


def spring_damper(axis: Sequence[float] | Arr, k: float, b: float, k_other: float, b_other: float) -> tuple[Arr, Arr]:
    """``K = k e e' + k_other (I - e e')`` and the same for ``B``: soft along ``e``, stiff across it."""
    e = np.asarray(axis, dtype=float)
    e = e / np.linalg.norm(e)
    along = np.outer(e, e)
    across = np.eye(3) - along
    return k * along + k_other * across, b * along + b_other * across


class Loop:
    """Router + three axis workers as processes on a free port (a plant per run); this process on the bus.

    Use as a context manager: every process it started is terminated (then killed) on exit.
    """

    def __init__(self, log_dir: Path, slide_mass_kg: float = arm_model.ArmParams().slide_mass_kg,
                 robot: str | None = None, ttl_s: float = 5.0, ready_timeout_s: float = 60.0) -> None:
        self.log_dir = Path(log_dir)
        self.slide_mass_kg = slide_mass_kg
        self.robot = robot or f"exp{os.getpid()}"
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.ttl_s = ttl_s
        self.ready_timeout_s = ready_timeout_s
        self.recorder = StateRecorder()
        self.health: dict[str, T.Health] = {}
        self.deadline: T.DeadlineReport | None = None
        self.errors: list[T.ErrorReport] = []  # rejections reported by any service
        self._procs: dict[str, tuple[subprocess.Popen[bytes], IO[bytes], Path]] = {}
        self._cmd: T.ImpedanceCommand | None = None
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._bus: Any = None
        self._pub: Any = None

    # -- processes --
    def _spawn(self, name: str, module: str, *args: str) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        path = self.log_dir / f"{name}.log"
        log = open(path, "wb")  # noqa: SIM115 - closed in _reap
        proc = subprocess.Popen([sys.executable, "-u", "-m", module, *args], cwd=ROOT, stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self._procs[name] = (proc, log, path)

    def _wait_ready(self, names: Sequence[str]) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        pending = set(names)
        while pending and time.monotonic() < deadline:
            for name in list(pending):
                proc, _, path = self._procs[name]
                if b" ready" in path.read_bytes():
                    pending.discard(name)
                elif proc.poll() is not None:
                    raise RuntimeError(f"{name} exited with {proc.returncode}: {path.read_text()[-2000:]}")
            time.sleep(0.05)
        if pending:
            raise RuntimeError(f"not ready after {self.ready_timeout_s} s: {sorted(pending)} (logs in {self.log_dir})")

    def _reap(self, name: str, timeout_s: float = 10.0) -> int | None:
        entry = self._procs.pop(name, None)
        if entry is None:
            return None
        proc, log, _ = entry
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        log.close()
        return proc.returncode

    def __enter__(self) -> Loop:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def start(self) -> None:
        from marble.runtime.config import BusConfig
        from marble.runtime.service import open_bus

        common = ["--connect", self.endpoint, "--robot", self.robot]
        self._spawn("router", "services.router", "--listen", self.endpoint)
        self._wait_ready(["router"])
        for i in range(3):
            self._spawn(f"axis{i}", "services.axis", "--axis", str(i), "--slide-mass", repr(self.slide_mass_kg),
                        *common)
        self._wait_ready([f"axis{i}" for i in range(3)])
        self._bus = open_bus(BusConfig(connect=(self.endpoint,)))
        # Not realtime: zenoh queues the samples for a Python thread of their own, so a busy moment here never
        # stalls the network thread that carries the plant's states (which would drop them).
        self._bus.subscribe(keys.state(self.robot), self.recorder)
        health = msgspec.msgpack.Decoder(T.Health)
        self._bus.subscribe(keys.health(self.robot, "*"), lambda s: self._on_health(health.decode(s.payload)))
        err = msgspec.msgpack.Decoder(T.ErrorReport)
        self._bus.subscribe(keys.error(self.robot), lambda s: self.errors.append(err.decode(s.payload)))
        dl = msgspec.msgpack.Decoder(T.DeadlineReport)
        self._bus.subscribe(keys.deadline(self.robot), lambda s: setattr(self, "deadline", dl.decode(s.payload)))
        self._pub = self._bus.publisher(keys.impedance(self.robot))
        threading.Thread(target=self._refresh, name="experiment-commands", daemon=True).start()

    def _on_health(self, h: T.Health) -> None:
        self.health[h.service] = h

    def start_service(self, name: str, module: str, *args: str) -> None:
        """Another service (e.g. ``services.supervisor``) on this loop's bus and robot; waits for its readiness."""
        self._spawn(name, module, "--connect", self.endpoint, "--robot", self.robot, *args)
        self._wait_ready([name])

    @property
    def bus(self) -> Any:
        """This process's bus session (for extra subscriptions and publishers)."""
        return self._bus

    def close(self) -> None:
        self._stop.set()
        for name in [n for n in self._procs if n != "router"]:
            self._reap(name)
        if self._bus is not None:
            self._bus.close()
            self._bus = None
        self._reap("router")

    # -- commands --
    def command(self, x0: Sequence[float] | Arr, stiffness: Arr, damping: Arr, v0: Sequence[float] = (0.0, 0.0, 0.0),
                label: str = "experiment") -> int:
        """Put an impedance command in force (re-sent every 0.1 s with a fresh stamp, so that even a machine too
        busy to run this process for a few seconds keeps it within its time-to-live); returns its seq."""
        with self._lock:
            self._seq += 1
            self._cmd = T.ImpedanceCommand(seq=self._seq, stamp_s=time.time(), ttl_s=self.ttl_s,
                                           x0=tuple(float(c) for c in x0),  # type: ignore[arg-type]
                                           v0=tuple(float(c) for c in v0),  # type: ignore[arg-type]
                                           stiffness=_mat(stiffness), damping=_mat(damping), label=label)
            self._pub.put(encode(self._cmd))
            return self._seq

    def _refresh(self) -> None:
        while not self._stop.wait(0.1):
            with self._lock:
                if self._cmd is not None and self._pub is not None:
                    self._cmd = msgspec.structs.replace(self._cmd, stamp_s=time.time())
                    self._pub.put(encode(self._cmd))

    def wait_axes(self, seq: int, timeout_s: float = 60.0) -> None:
        """Until every axis worker's health acknowledges command ``seq`` (health comes every 0.5 s; a busy
        machine can delay it by seconds); a rejection of ``seq`` fails at once, with its reason."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all((h := self.health.get(f"axis{i}")) is not None and h.cmd_seq == seq for i in range(3)):
                return
            refused = [e for e in self.errors if e.seq == seq]
            if refused:
                raise RuntimeError(f"command {seq} refused by {refused[0].service}: {refused[0].reason}")
            time.sleep(0.05)
        acks = {f"axis{i}": getattr(self.health.get(f"axis{i}"), "cmd_seq", None) for i in range(3)}
        raise RuntimeError(f"the axis workers did not acknowledge command {seq} in {timeout_s} s: {acks}")

    # -- plant runs --
    def start_plant(self, *args: str) -> None:
        """A lockstep plant with ``args`` (e.g. ``--q0``, ``--noise``, ``--wall``, ``--duration``)."""
        self._reap("plant")
        self.recorder.reset()
        self.deadline = None
        self._spawn("plant", "services.plant", "--clock", "lockstep", "--slide-mass", repr(self.slide_mass_kg),
                    "--connect", self.endpoint, "--robot", self.robot, *args)

    def wait_plant(self, timeout_s: float, poll: Callable[[], None] | None = None, interval_s: float = 0.2) -> Trace:
        """Until the plant exits by itself (``--duration``), calling ``poll`` every ``interval_s``; the states
        it published."""
        proc = self._procs["plant"][0]
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the plant did not finish in {timeout_s:.0f} s")
            self.recorder.drain()
            if poll is not None:
                poll()
            time.sleep(interval_s)
        time.sleep(0.2)  # the last states in flight
        code = self._reap("plant")
        if code != 0:
            raise RuntimeError(f"the plant exited with {code} (log: {self.log_dir / 'plant.log'})")
        return self.recorder.trace()

    def stop_plant(self) -> Trace:
        self._reap("plant")
        return self.recorder.trace()

    def sim_time(self) -> float:
        s = self.recorder.latest()
        return -1.0 if s is None else s.t_s

# --- the optimal impedance in the loop ----------------------------------------------------------------------


@dataclass(frozen=True)
class OptimalSetup:
    """``marble experiment optimal``: SI units; defaults keep the whole grid inside the axis workers' envelope."""

    mass_kg: float = 3.0  # the radial axis' mass: the slide mass of the plant and of the axis workers' model
    force_tol_n: float = 12.0
    position_tol_m: float = 0.01  # k_opt = 1200 N/m, b_opt = 84.9 N s/m for 3 kg
    noise_n2s: float = 5.0  # S: end-point force white noise, N^2 s (1.7 mm rms at the optimum)
    grid: int = 5
    span: float = 4.0  # the grid runs from k_opt/span to k_opt*span (and the same for b)
    duration_s: float = 10.0  # cost window of every grid point, after settle_s
    settle_s: float = 1.0
    var_duration_s: float | None = None  # the run at the optimum; None: needed_duration (a sound 10 % test)
    var_tol: float = 0.10
    sigmas: float = 3.0
    seed: int = 1
    radius_m: float = 0.6
    rate_hz: float = 1000.0
    k_across_n_per_m: float = 3000.0  # the other two axes: stiff and damped, so only the radial axis moves
    b_across_ns_per_m: float = 200.0

    @property
    def q0(self) -> tuple[float, float, float]:
        return (0.0, 0.0, self.radius_m)

    @property
    def arm(self) -> arm_model.ArmParams:
        return arm_model.ArmParams(slide_mass_kg=self.mass_kg)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def optimum(self) -> impedance.OptimalImpedance:
        return impedance.optimal_impedance(self.mass_kg, self.force_tol_n, self.position_tol_m)

    def grid_values(self) -> tuple[Arr, Arr]:
        opt = self.optimum()
        return grid_axis(opt.k, self.span, self.grid), grid_axis(opt.b, self.span, self.grid)

    def var_run_s(self) -> float:
        if self.var_duration_s is not None:
            return self.var_duration_s
        opt = self.optimum()
        return math.ceil(needed_duration(self.mass_kg, opt.k, opt.b, self.period_s, self.var_tol, self.sigmas))

    def radial_axis(self) -> tuple[Arr, float]:
        """The unit radial direction at ``q0`` and its end-point eigen-mass; checks it is an eigen-axis."""
        q0 = np.asarray(self.q0)
        e = arm_model.forward_kinematics(q0, self.arm) - np.array([0.0, 0.0, self.arm.shoulder_height_m])
        e /= np.linalg.norm(e)
        lam = arm_model.end_point_inertia(q0, self.arm)
        m = float(e @ lam @ e)
        if np.linalg.norm(lam @ e - m * e) > 1e-9 * m or abs(m - self.mass_kg) > 1e-9 * self.mass_kg:
            raise ValueError(f"the radial direction {e} is not an eigen-axis of mass {self.mass_kg} kg at q0 "
                             f"{self.q0}: end-point inertia {lam.tolist()}")
        return e, m

    def check(self, envelope: Envelope = Envelope()) -> None:
        """Refuse a grid the axis workers would reject (stiffness / damping above the envelope)."""
        for name, value in asdict(self).items():
            if isinstance(value, float) and name not in ("settle_s",) and not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.grid < 1 or (self.span <= 1.0 and self.grid > 1):
            raise ValueError("grid must be >= 1 and span > 1")
        ks, bs = self.grid_values()
        k_max = max(float(ks.max()), self.k_across_n_per_m)
        b_max = max(float(bs.max()), self.b_across_ns_per_m)
        if k_max > envelope.max_stiffness_n_per_m or b_max > envelope.max_damping_ns_per_m:
            raise ValueError(
                f"the grid needs k up to {k_max:.0f} N/m and b up to {b_max:.0f} N s/m, beyond the axis workers' "
                f"envelope ({envelope.max_stiffness_n_per_m:.0f} N/m, {envelope.max_damping_ns_per_m:.0f} N s/m): "
                "use a smaller --span or other tolerances")
        self.radial_axis()


@dataclass(frozen=True)
class PointResult:
    """One grid point: measured over the common cost window (cost) and the whole run (variances)."""

    i: int  # index of k
    j: int  # index of b
    k_n_per_m: float
    b_ns_per_m: float
    zeta: float
    cost: float  # <(F/Ftol)^2 + (X/Xtol)^2> over the common window
    cost_theory: float
    cost_sampled: float  # the same for the 1 kHz sampled loop
    var_x_m2: float
    var_x_theory: float  # S/(2bk)
    var_x_sampled: float
    var_v_m2s2: float
    var_v_theory: float  # S/(2bm)
    var_v_sampled: float
    rel_std_x: float  # standard error of var_x / var_x_theory from the run length
    rel_std_v: float
    mean_x_m: float
    twin_error: float  # rms(X - X of linear_response to the recorded noise) / rms(X): the loop is that system
    noise_measured_n2s: float  # var(f_ext along the axis) * h over the run
    run_s: float  # simulated seconds used for the variances
    samples: int
    missing: int  # states not received by the experiment
    cmd_in_force: float  # fraction of states whose efforts used this point's command
    deadline_misses: int  # plant cycles closed without every effort (DeadlineReport.cycles_missed)
    wall_s: float

    @property
    def ratio_x(self) -> float:
        return self.var_x_m2 / self.var_x_theory

    @property
    def ratio_v(self) -> float:
        return self.var_v_m2s2 / self.var_v_theory


def analyse_point(trace: Trace, setup: OptimalSetup, i: int, j: int, k: float, b: float, seq: int,
                  x0: Arr, axis: Arr, deadline_misses: int = 0, wall_s: float = 0.0) -> PointResult:
    """The cost over the common window and the variances over the whole run (after settling)."""
    m, s, h = setup.mass_kg, setup.noise_n2s, setup.period_s
    run = trace.window(setup.settle_s)
    if len(run.t_s) < 10:
        raise RuntimeError(f"only {len(run.t_s)} states after settling: the run did not happen")
    x = (run.x - x0) @ axis
    v = run.v @ axis
    cw = run.t_s < setup.settle_s + setup.duration_s
    f = k * x[cw] + b * v[cw]
    cost = float(np.mean((f / setup.force_tol_n) ** 2 + (x[cw] / setup.position_tol_m) ** 2))
    p = sampled_covariance(m, k, b, s, h)
    kb = np.array([k, b])
    run_s = len(run.t_s) * h
    twin = twin_error(trace, setup.mass_kg, k, b, h, x0, axis, setup.settle_s)
    sx, sv = variance_rel_std(m, k, b, run_s)
    return PointResult(
        i=i, j=j, k_n_per_m=k, b_ns_per_m=b, zeta=impedance.damping_ratio(k, b, m), cost=cost,
        cost_theory=impedance.expected_cost_rate(m, k, b, s, setup.force_tol_n, setup.position_tol_m),
        cost_sampled=float(kb @ p @ kb) / setup.force_tol_n**2 + p[0, 0] / setup.position_tol_m**2,
        var_x_m2=float(np.var(x)), var_x_theory=s / (2 * b * k), var_x_sampled=float(p[0, 0]),
        var_v_m2s2=float(np.var(v)), var_v_theory=s / (2 * b * m), var_v_sampled=float(p[1, 1]),
        rel_std_x=sx, rel_std_v=sv, mean_x_m=float(np.mean(x)), twin_error=twin,
        noise_measured_n2s=float(np.var(run.f_ext @ axis) * h), run_s=run_s, samples=len(run.t_s),
        missing=trace.missing, cmd_in_force=float(np.mean(trace.window(h / 2).cmd_seq == seq)),
        deadline_misses=deadline_misses, wall_s=wall_s)


def twin_error(trace: Trace, mass: float, k: float, b: float, period_s: float, x0: Arr, axis: Arr,
               after_s: float = 0.0) -> float:
    """``rms(X - X_twin) / rms(X)`` after ``after_s``: ``X_twin`` is :func:`linear_response` to the recorded
    disturbance (``PlantState.f_ext`` of state n+1 is the force held over period n), started from the measured
    state at the beginning of every run of consecutive states (a state the recorder missed breaks the chain)."""
    x = (trace.x - x0) @ axis
    v = trace.v @ axis
    w = trace.f_ext @ axis
    twin = np.full(len(x), np.nan)
    breaks = np.flatnonzero(np.diff(trace.seq) != 1) + 1
    for lo, hi in zip(np.r_[0, breaks], np.r_[breaks, len(x)], strict=True):
        twin[lo:hi] = linear_response(w[lo + 1:hi], mass, k, b, period_s, (float(x[lo]), float(v[lo])))[:, 0]
    keep = trace.t_s >= after_s
    if keep.sum() < 2:
        return math.nan
    err = x[keep] - twin[keep]
    return float(np.sqrt(np.mean(err**2) / np.mean(x[keep] ** 2)))


@dataclass(frozen=True)
class OptimalReport:
    setup: OptimalSetup
    axis: tuple[float, float, float]
    axis_mass_kg: float
    optimum: impedance.OptimalImpedance
    var_run_s: float
    var_needed_s: float
    points: list[PointResult]
    wall_s: float = 0.0
    checks: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c["passed"] for c in self.checks.values())


def judge(report: OptimalReport) -> dict[str, Any]:
    """The two checks: the measured minimum sits in the predicted optimum's cell; the variances at the optimum
    match ``S/(2bk)`` and ``S/(2bm)`` within ``var_tol``. Plus the loop's integrity (every state in force)."""
    s, n = report.setup, report.setup.grid
    pts = report.points
    cost = np.full((n, n), np.nan)
    for p in pts:
        cost[p.i, p.j] = p.cost
    i, j = np.unravel_index(int(np.nanargmin(cost)), cost.shape)
    cells = nearest_cells(n)
    best = next(p for p in pts if (p.i, p.j) == (i, j))
    opt = report.optimum
    step = math.log(s.span) * 2 / (n - 1) if n > 1 else 0.0
    checks: dict[str, Any] = {
        "minimum": {
            "passed": int(i) in cells and int(j) in cells,
            "measured_k_n_per_m": best.k_n_per_m, "measured_b_ns_per_m": best.b_ns_per_m,
            "predicted_k_n_per_m": opt.k, "predicted_b_ns_per_m": opt.b,
            "grid_step_factor": math.exp(step),
            "cost_at_minimum": best.cost, "theory_at_minimum": best.cost_theory,
        }
    }
    centre = [p for p in pts if p.i in cells and p.j in cells and n % 2 == 1]
    if centre:
        c = centre[0]
        checks["variances"] = {
            "passed": abs(c.ratio_x - 1) <= s.var_tol and abs(c.ratio_v - 1) <= s.var_tol,
            "k_n_per_m": c.k_n_per_m, "b_ns_per_m": c.b_ns_per_m, "run_s": c.run_s, "tolerance": s.var_tol,
            "var_x_over_theory": c.ratio_x, "var_v_over_theory": c.ratio_v,
            "rel_std_x": c.rel_std_x, "rel_std_v": c.rel_std_v,
            "sampled_loop_bias_x": c.var_x_sampled / c.var_x_theory - 1,
            "sampled_loop_bias_v": c.var_v_sampled / c.var_v_theory - 1,
        }
    else:
        checks["variances"] = {"passed": False, "reason": "an odd --grid puts a point at the predicted optimum"}
    # A lockstep timeout makes the plant reuse an axis's previous effort for one period: a one-period error
    # of ~b dV (a few N against ~80 N of noise per period), harmless if rare; so is a state the recorder missed
    # (the statistics lose one sample). A period without the command (its time-to-live ran out) is not harmless
    # but a handful in 10^5 is below anything measured here.
    checks["loop"] = {
        "passed": all(p.cmd_in_force >= 0.9995 and p.missing <= 0.01 * p.samples
                      and p.deadline_misses <= 0.01 * p.samples and p.twin_error < 0.02 for p in pts),
        "states_missing": sum(p.missing for p in pts), "deadline_misses": sum(p.deadline_misses for p in pts),
        "cycles": sum(round(p.run_s * s.rate_hz + s.settle_s * s.rate_hz) for p in pts),
        "min_cmd_in_force": min(p.cmd_in_force for p in pts),
        "max_twin_error": max(p.twin_error for p in pts),
    }
    return checks


def run_point(loop: Loop, setup: OptimalSetup, k: float, b: float, run_s: float, i: int = 0,
              j: int = 0) -> PointResult:
    """One fresh lockstep plant at ``q0`` for ``run_s`` simulated seconds, held by ``k, b`` along the radial axis
    against the noise of ``setup`` (its seed: the same sequence every time)."""
    axis, _ = setup.radial_axis()
    x0 = arm_model.forward_kinematics(np.asarray(setup.q0), setup.arm)
    stiff, damp = spring_damper(axis, k, b, setup.k_across_n_per_m, setup.b_across_ns_per_m)
    seq = loop.command(x0, stiff, damp, label=f"optimal k={k:.0f} b={b:.1f}")
    loop.wait_axes(seq)
    t0 = time.monotonic()
    q0 = ",".join(repr(c) for c in setup.q0)
    direction = ",".join(repr(float(c)) for c in axis)
    loop.start_plant(f"--q0={q0}", f"--duration={run_s!r}", f"--rate={setup.rate_hz!r}",
                     f"--noise={setup.noise_n2s!r}", f"--noise-direction={direction}", f"--seed={setup.seed}")
    trace = loop.wait_plant(timeout_s=60.0 + 20.0 * run_s)
    dl = loop.deadline
    return analyse_point(trace, setup, i, j, k, b, seq, x0, axis,
                         deadline_misses=0 if dl is None else dl.cycles_missed, wall_s=time.monotonic() - t0)


def run_optimal(setup: OptimalSetup, log_dir: Path, progress: Callable[[str], None] = print) -> OptimalReport:
    """Sweep the grid in the real loop; every point is a fresh lockstep plant with the same noise seed."""
    setup.check()
    axis, mass = setup.radial_axis()
    opt = setup.optimum()
    ks, bs = setup.grid_values()
    var_run = setup.var_run_s()
    need = needed_duration(setup.mass_kg, opt.k, opt.b, setup.period_s, setup.var_tol, setup.sigmas)
    cells = nearest_cells(setup.grid)
    order = sorted(((i, j) for i in range(setup.grid) for j in range(setup.grid)),
                   key=lambda ij: (ij[0] not in cells or ij[1] not in cells, ij))  # the optimum first
    points: list[PointResult] = []
    started = time.monotonic()
    with Loop(log_dir, slide_mass_kg=setup.mass_kg) as loop:
        for n, (i, j) in enumerate(order, 1):
            k, b = float(ks[i]), float(bs[j])
            centre = setup.grid % 2 == 1 and i in cells and j in cells
            run_s = setup.settle_s + max(setup.duration_s, var_run if centre else 0.0)
            p = run_point(loop, setup, k, b, run_s, i, j)
            points.append(p)
            progress(f"[{n:2d}/{len(order)}] k {k:7.1f} N/m  b {b:6.1f} N s/m  zeta {p.zeta:4.2f} | "
                     f"cost {p.cost:6.3f} (theory {p.cost_theory:6.3f}) | var X {p.ratio_x:5.3f}, "
                     f"V {p.ratio_v:5.3f} x theory (+-{100 * p.rel_std_x:.0f} %, +-{100 * p.rel_std_v:.0f} %) | "
                     f"twin {100 * p.twin_error:.2f} % | {run_s:.0f} s simulated in {p.wall_s:.1f} s")
    report = OptimalReport(setup=setup, axis=(float(axis[0]), float(axis[1]), float(axis[2])), axis_mass_kg=mass,
                           optimum=opt, var_run_s=var_run, var_needed_s=need, points=points,
                           wall_s=time.monotonic() - started)
    return replace(report, checks=judge(report))


def estimated_sim_s(setup: OptimalSetup) -> float:
    """Simulated seconds the sweep needs (the wall time is this over the loop's real-time factor, plus ~3 s of
    plant start per point)."""
    n = setup.grid * setup.grid
    extra = max(0.0, setup.var_run_s() - setup.duration_s) if setup.grid % 2 else 0.0
    return n * (setup.settle_s + setup.duration_s) + extra


def iter_rows(report: OptimalReport) -> Iterator[dict[str, float | int]]:
    for p in sorted(report.points, key=lambda p: (p.i, p.j)):
        row = asdict(p)
        row["var_x_over_theory"] = p.ratio_x
        row["var_v_over_theory"] = p.ratio_v
        yield row


# --- contact ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContactSetup:
    """A wall ``x = wall_x_m`` in front of the arm (solid beyond; outward normal ``(-1, 0, 0)``), the arm at
    elevation 0 and height ``shoulder_height``; phases in simulated time (s)."""

    wall_x_m: float = 0.65
    wall_k_n_per_m: float = 2e4
    depth_m: float = 0.01  # the virtual position this far into the wall
    k_high_n_per_m: float = 1000.0
    k_low_n_per_m: float = 250.0
    b_normal_ns_per_m: float = 100.0
    k_across_n_per_m: float = 3000.0
    b_across_ns_per_m: float = 200.0
    start_radius_m: float = 0.64  # 1 cm in front of the wall
    slide_m: float = 0.05  # along the wall (world y)
    slide_speed_mps: float = 0.05
    settle_s: float = 1.5
    window_s: float = 0.5

    def series_force(self, k: float) -> float:
        """Steady normal force of the commanded spring in series with the wall: ``k d k_w / (k + k_w)``."""
        return k * self.depth_m * self.wall_k_n_per_m / (k + self.wall_k_n_per_m)

    def phases(self) -> list[tuple[str, float, float]]:
        """(name, start, end) in simulated seconds: press, slide along the wall, hold there, press softer."""
        slide = self.slide_m / self.slide_speed_mps
        t1 = self.settle_s
        t2 = t1 + slide
        t3 = t2 + self.settle_s
        return [("press", 0.0, t1), ("slide", t1, t2), ("hold", t2, t3), ("soft", t3, t3 + self.settle_s)]


@dataclass(frozen=True)
class ContactPhase:
    name: str
    k_n_per_m: float
    force_mean_n: float  # normal interface force (PlantState.f_contact along the outward normal), last window
    force_std_n: float
    force_min_n: float
    force_max_n: float
    predicted_n: float  # k d k_w / (k + k_w)
    rigid_n: float  # k d
    y_m: float  # end-point along the wall at the end of the phase


def run_contact(setup: ContactSetup, loop: Loop, timeout_s: float = 120.0) -> list[ContactPhase]:
    """Press, slide, hold and press softer against the wall in the real loop (``loop`` already started)."""
    arm = arm_model.ArmParams(slide_mass_kg=loop.slide_mass_kg)
    z = arm.shoulder_height_m
    normal = np.array([-1.0, 0.0, 0.0])
    phases = setup.phases()
    t_end = phases[-1][2]
    x_in = setup.wall_x_m + setup.depth_m

    def target(t: float) -> tuple[float, tuple[float, float, float], tuple[float, float, float]]:
        name, t0, _ = next(p for p in phases if t < p[2]) if t < t_end else phases[-1]
        if name == "press":
            return setup.k_high_n_per_m, (x_in, 0.0, z), (0.0, 0.0, 0.0)
        if name == "slide":
            u = setup.slide_speed_mps
            return setup.k_high_n_per_m, (x_in, u * (t - t0), z), (0.0, u, 0.0)
        k = setup.k_high_n_per_m if name == "hold" else setup.k_low_n_per_m
        return k, (x_in, setup.slide_m, z), (0.0, 0.0, 0.0)

    def send(t: float) -> int:
        k, x0, v0 = target(t)
        stiff, damp = spring_damper(normal, k, setup.b_normal_ns_per_m, setup.k_across_n_per_m,
                                    setup.b_across_ns_per_m)
        return loop.command(x0, stiff, damp, v0, label=f"contact k={k:.0f}")

    loop.wait_axes(send(0.0))
    wall = f"-1,0,0,{-setup.wall_x_m!r},{setup.wall_k_n_per_m!r}"  # "=": argparse takes "-1,..." for an option
    loop.start_plant(f"--q0=0,0,{setup.start_radius_m!r}", f"--wall={wall}", f"--duration={t_end + 0.05!r}")
    last_sent: tuple[float, object] = (-1.0, None)

    def poll() -> None:
        nonlocal last_sent
        t = loop.sim_time()
        key = target(max(t, 0.0))
        if t >= 0 and (key != last_sent[1] and t - last_sent[0] > 0.005):  # <= 200 Hz of simulated time
            send(t)
            last_sent = (t, key)

    trace = loop.wait_plant(timeout_s=timeout_s, poll=poll, interval_s=0.002)
    force = trace.f_contact @ normal  # the wall pushes out of the wall: positive while in contact
    out = []
    for name, t0, t1 in phases:
        start = t0 + 0.2 if name == "slide" else t1 - setup.window_s  # the slide: all of it once it is moving
        w = (trace.t_s >= start) & (trace.t_s < t1)
        k = target(t0)[0]
        f = force[w]
        out.append(ContactPhase(name=name, k_n_per_m=k, force_mean_n=float(f.mean()), force_std_n=float(f.std()),
                                force_min_n=float(f.min()), force_max_n=float(f.max()),
                                predicted_n=setup.series_force(k), rigid_n=k * setup.depth_m,
                                y_m=float(trace.x[w][-1, 1])))
    return out
