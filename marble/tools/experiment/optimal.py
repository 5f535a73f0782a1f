"""``marble experiment optimal``: the optimal impedance under white-noise forcing, measured on a grid."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from marble.core import arm as arm_model
from marble.core import impedance
from marble.messages.validate import Envelope
from marble.tools.experiment.harness import Loop, Trace, spring_damper
from marble.tools.experiment.stats import (
    grid_axis,
    linear_response,
    nearest_cells,
    needed_duration,
    sampled_covariance,
    variance_rel_std,
)

Arr = NDArray[np.float64]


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
