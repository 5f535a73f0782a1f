"""What ``marble up`` starts (the router and every service as child processes, with their arguments) and what it
reports at the end."""

from __future__ import annotations

import math
import os

from marble.messages import types as T
from marble.messages.validate import envelope_arguments
from marble.robot import DEFAULT_MODEL
from marble.runtime.config import DEFAULT_LEASE_MS, LEASE_ENV
from marble.services.supervisor import identity
from marble.services.supervisor.children import Child, Children, python_module
from marble.services.supervisor.supervisor import Supervisor, SupervisorConfig

# --- the embedded system ------------------------------------------------------------------------------------


def child_bus_args(config: SupervisorConfig, role: str) -> list[str]:
    """A child's own security options: its role's certificate (``--tls-dir``) and the zenoh file (the ACL)."""
    return identity.child_bus_args(role, config.tls_dir, config.common.bus.config_file)


def lease_args(config: SupervisorConfig) -> list[str]:
    """``--lease-ms`` for every child when it is not the default. A node is declared gone by the others after the
    lease it announces itself, not theirs: a hung plant is seen after the plant's lease, whatever the supervisor's
    (measured, zenoh 1.10.2: ``marble up --lease-ms 300`` that kept it to itself saw a SIGSTOPped plant go after
    1.0 s, the default lease; handed on, after 0.3 s)."""
    lease_ms = config.common.bus.lease_ms
    theirs = (os.environ.get(LEASE_ENV) or str(DEFAULT_LEASE_MS)).strip()  # what a child takes without the option
    return [] if str(lease_ms) == theirs else ["--lease-ms", str(lease_ms)]


def router_child(config: SupervisorConfig) -> Child:
    lowlatency = ["--lowlatency"] if config.common.bus.lowlatency else []
    return Child("router", python_module("marble.services.router", "--listen", config.router_endpoint, *lowlatency,
                                         *lease_args(config), *child_bus_args(config, "router")))


def axis_groups(n_axes: int, per_worker: int = 1) -> list[range]:
    """The axes of each axis process: one each (the paper's processor per joint), or ``per_worker`` consecutive
    axes (the last process takes what is left)."""
    return [range(a, min(a + per_worker, n_axes)) for a in range(0, n_axes, per_worker)]


def axis_child_name(axes: range) -> str:
    """``axis3`` for one axis, ``axis4-6`` for the process that serves axes 4, 5 and 6."""
    return f"axis{axes[0]}" if len(axes) == 1 else f"axis{axes[0]}-{axes[-1]}"


def service_children(config: SupervisorConfig) -> list[Child]:
    common = ["--robot", config.common.robot, "--connect", config.router_endpoint]
    if config.common.bus.lowlatency:
        common.append("--lowlatency")
    common += lease_args(config)
    common += list(config.extra_service_args)
    plant = ["--rate", str(config.rate_hz), "--clock", config.clock]
    if config.duration_s is not None:
        plant += ["--duration", str(config.duration_s)]
    model = config.policy.model
    n_axes = config.policy.kin.n
    modelled = ["--model", model] if model != DEFAULT_MODEL else []  # the rrp's command lines as they were
    plant += modelled
    perception = ["--scenario", config.scenario, *modelled]
    if config.invaders is not None:
        perception += ["--invaders", str(config.invaders)]
    # SCHED_FIFO only when paced by the wall clock: a lockstep loop runs flat out and at real-time priority it
    # would starve everything else on the machine
    fifo = config.common.realtime_priority > 0 and config.clock == "realtime"
    rt = ["--rt-priority", str(config.common.realtime_priority)] if fifo else []
    # a lockstep loop gains from fast wake-ups too (1.8x -> 2.9x real time measured): the CPUs idle between hops
    fast = ["--fast-wake"] if not fifo and (config.common.fast_wake or (
        config.clock == "lockstep" and config.common.realtime_priority > 0)) else []
    # the plant is the loop's clock: one level above the axes, so its tick preempts an axis that is mid-answer
    # instead of waiting for it (equal SCHED_FIFO priorities never preempt each other)
    rt_plant = ["--rt-priority", str(min(99, config.common.realtime_priority + 1))] if fifo else list(fast)
    rt = rt or list(fast)
    if config.rt_cpus:
        rt += ["--cpus", config.rt_cpus]
        rt_plant += ["--cpus", config.rt_cpus]
    env = [a for item in envelope_arguments(config.envelope) for a in ("--envelope", item)]
    # a process of several axes is one child: restarted as a unit, ready when each of its axes is, hung when one
    # of their tokens is gone
    children: list[Child] = []
    for axes in axis_groups(n_axes, config.axes_per_worker):
        first, grouped = axes[0], len(axes) > 1
        count = ["--axes", str(len(axes))] if grouped else []
        children.append(Child(axis_child_name(axes), python_module(
            "marble.services.axis", "--axis", str(first), *count, *modelled, *rt, *env, *common,
            *child_bus_args(config, f"axis{first}")), services=tuple(f"axis{i}" for i in axes) if grouped else ()))
    children.append(Child("perception", python_module("marble.services.perception", *perception, *common,
                                                      *child_bus_args(config, "perception"))))
    if config.dashboard:
        dash = ["--rrd", str(config.rrd_path)] if config.rrd_path else []
        children.append(Child("dashboard", python_module("marble.services.dashboard", *dash, *modelled, *common,
                                                         *child_bus_args(config, "dashboard"))))
    children.append(Child("plant", python_module("marble.services.plant", *plant, *rt_plant, *common,
                                                 *child_bus_args(config, "plant")), finishes=True))
    return children


def report(sup: Supervisor, children: Children, wall_s: float) -> dict[str, object]:
    m = sup.monitor
    dl = m.deadline
    cycles = dl.cycles if dl else 0
    n = len(dl.on_time) if dl else sup.config.policy.kin.n
    misses = [cycles - b for b in dl.on_time] if dl else [0] * n
    lat = dl.latency_total_us if dl else T.Latency()
    restarts = {c.name: c.restarts for c in children.children.values() if c.restarts}
    recovery = [r for c in children.children.values() for r in c.recovery_s]
    # rejected messages of every service: the error reports seen on the error key (exact, immediate, and they
    # survive a restart of the reporting service, unlike its Health.rejected), plus this service's own count
    rejected_by_service, rejected_by_key = m.errors.totals()
    return {
        "scenario": sup.config.scenario,
        "clock": sup.config.clock,
        "duration_s": dl.t_s if dl else 0.0,
        "wall_s": wall_s,
        "rate_hz": sup.config.rate_hz,
        "cycles": cycles,
        "deadline_misses": {f"axis{i}": misses[i] for i in range(n)},
        "late": {f"axis{i}": dl.late[i] for i in range(n)} if dl else {},
        "braked_periods": {f"axis{i}": dl.brake[i] for i in range(n)} if dl else {},
        "cycles_missed": dl.cycles_missed if dl else 0,
        "miss_rate": (dl.cycles_missed / cycles) if dl and cycles else 0.0,
        "overruns": dl.overruns if dl else 0,
        "cycle_latency_us": {"p50": lat.p50, "p99": lat.p99, "p999": lat.p999, "max": lat.max},
        "min_clearance_m": m.min_clearance if math.isfinite(m.min_clearance) else None,
        "collisions": m.collisions,  # the arm moved into an invader: a control failure
        "collisions_by_invader": m.collisions_by_invader,  # an invader ran into the arm: counted, not judged
        "link_collisions": m.link_collisions,  # any link entered an invader (whoever moved)
        "min_link_clearance_m": m.min_link_clearance if math.isfinite(m.min_link_clearance) else None,
        "targets_reached": sup.targets_reached,
        "targets_total": len(sup.scenario.targets),
        "max_speed_mps": m.max_speed,
        "speed_bound_mps": m.max_bound,
        "speed_bound_violations": m.bound_violations,
        "speed_bound_violation_first": m.violations,
        "min_speed_margin_mps": m.min_bound_margin if math.isfinite(m.min_bound_margin) else None,
        "safe_stops": sup.safe_stops,
        "restarts": sum(restarts.values()),
        "failed_services": sorted(c.name for c in children.children.values() if c.failed),  # could not be restarted
        "restarts_by_service": restarts,
        "recovery_s": recovery,
        "rejected_messages": sum(rejected_by_service.values()),
        "rejected_by_service": rejected_by_service,
        "rejected_by_key": rejected_by_key,
        "rejected_last_reason": m.errors.last_reasons(),  # per service: why its last refusal was
        "envelope_refusals": sup.envelope_refusals,
        "safe_stop_lowered": sup.safe_stop_lowered,
        "max_interface_force_n": m.max_interface_force,
        "commands_sent": sup.seq,
        "realtime_factor": loop_speed(dl, m.deadline_first, wall_s),
        # each axis worker's last health figures: answered, refusals, limits hit, fades and the posture's account
        "axis_figures": {name: dict(f) for name, f in sorted(m.figures.items()) if name.startswith("axis")},
    }


def loop_speed(last: T.DeadlineReport | None, first: T.DeadlineReport | None, wall_s: float) -> float:
    """Simulated seconds per wall second of the loop itself: the plant's clock against the wall clock between its
    first and last deadline reports (every 0.1 s of simulated time), so not the run's start-up and teardown (~0.5 s
    of a short lockstep run); the whole run's wall time if the reports span less than a second."""
    if last is None:
        return 0.0
    if first is not None and last.stamp_s - first.stamp_s >= 1.0:
        return (last.t_s - first.t_s) / (last.stamp_s - first.stamp_s)
    return last.t_s / wall_s if wall_s > 0 else 0.0


def summary_text(r: dict[str, object]) -> str:
    lat = r["cycle_latency_us"]
    assert isinstance(lat, dict)
    return "\n".join(
        [
            f"marble: {r['scenario']} scenario, {r['clock']} clock at {r['rate_hz']:g} Hz",
            f"  simulated {r['duration_s']:.2f} s in {r['wall_s']:.2f} s wall ({r['realtime_factor']:.2f}x real time), "
            f"{r['cycles']} cycles",
            f"  targets reached     {r['targets_reached']} of {r['targets_total']}",
            f"  collisions          {r['collisions']}   (min clearance {_mm(r['min_clearance_m'])}{_by_invader(r)})",
            f"  link collisions     {r['link_collisions']}   (min clearance {_mm(r['min_link_clearance_m'])}, "
            f"every link as a capsule)",
            f"  top speed           {r['max_speed_mps']:.3f} m/s  (energy bound {r['speed_bound_mps']:.3f} m/s, "
            f"{r['speed_bound_violations']} violations)",
            f"  deadline misses     {r['cycles_missed']} cycles ({100 * float(r['miss_rate']):.3f} %), per axis "  # type: ignore[arg-type]
            f"{list(r['deadline_misses'].values())}",  # type: ignore[attr-defined]
            f"  cycle latency       p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, p99.9 {lat['p999']:.0f} us, "
            f"max {lat['max']:.0f} us",
            f"  safe stops {r['safe_stops']}, restarts {r['restarts']}, rejected messages {r['rejected_messages']}",
        ]
    )


def _mm(metres: object) -> str:
    return "n/a" if not isinstance(metres, float) else f"{metres * 1000:.0f} mm"


def _by_invader(r: dict[str, object]) -> str:
    n = r.get("collisions_by_invader", 0)
    return f"; {n} by an invader running into the arm" if n else ""
