"""The supervisor's policy step, pure: ``step(state, inputs, params) -> (state, output)`` (no bus, no clock).

Inputs are the latest observations (plant state, invaders, deadline report), the client's task and the wall
clock; the state is everything the supervisor remembers between steps (the target it is after and since when it
has settled there, the safe mode and what ends it, the time of the last command, the counters); the output is the
impedance command to publish with its a-priori speed bound, or none when no command is due, and the events to
say. The shell (:class:`marble.services.supervisor.supervisor.Supervisor`) holds the state, reads the inputs,
publishes and prints.

A command is due when ``command_period_s`` of simulated time has passed since the last one (the plant's clock,
so a lockstep run re-commands at the same simulated instants as a real-time one); a plant whose clock went back
was restarted, and is commanded at once. A state that comes more than ``stale_state_s`` after its stamp is not
commanded from (:data:`STALE_STATE_S` says why). At each command, in this order:

* **deadlines**: ``safe_stop_brakes`` braked periods of one axis between two deadline reports (or 40 % of the
  periods between them, when that is fewer: a report every 0.1 s holds 12 periods at 125 Hz) stop safely; the
  safe stop is left once no axis was braked for ``safe_release_s`` of wall time;
* **interface force**: a measured ``|f_contact|`` above the envelope's limit stops safely (released the same way);
* **targets**: near a target (``reach_tol_m``) and slow (``settle_speed_mps``) for ``settle_time_s`` of simulated
  time reaches it; one not reached in ``target_timeout_s`` is given up;
* **command**: the safe stop, the hold task's or the reach (:mod:`.policy`); an own command outside the envelope
  (the first line, a little stricter on speed than the axes) is replaced by the safe stop. A hold whose spring would
  leave the envelope from where the arm is (a stiff hold far from its target stores more energy than the speed
  limit allows) is a reach toward the target until the hold fits: a reach, then the optimal hold.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import msgspec
import numpy as np

from marble.messages import types as T
from marble.messages.validate import Envelope, Rejected, check_impedance, check_speed_bound
from marble.services.supervisor import policy

# A command's a-priori bound is the energy of the state it is planned from: it holds if the command takes effect from
# that state. A link that held the plant's states delivers them late, in a burst (the axes' host cut off for 2 s,
# then healed: 1.3 s of states within 0.1 s), and every 20 ms of their simulated time was commanded: 14 commands in
# 80 ms, planned from states 1.3 to 0.2 s old, their bounds those of the braked arm at rest then, while the first of
# them (a hill at the end-point) had already set the arm moving at 0.02-0.04 m/s: 2-4 states over bounds of ~1e-6
# m/s, in half the runs. Observed states otherwise come 3 ms after their stamp (p99 8 ms; 0.05 s at the warm-up,
# whose state 0 is re-sent every 50 ms). 0.1 s also stopped the commands on a loaded machine (a CPU hog beside the
# tests: states reached a starved supervisor >0.1 s late, its commands expired and the axes held); at 0.25 s (the
# commands' ttl) the healed partition gave 0 violations in 5 of 5 runs, and later 2-3 in 3 of 5 (CI, 2026-12-17):
# within 0.25 s a plan is still from the past, so the monitor judges a state over its command's a-priori bound by
# the energy the command took effect with (Monitor._bound_where_it_took_effect). Hosts' clocks must agree to well
# within this.
STALE_STATE_S = 0.25


@dataclass(frozen=True, slots=True)
class StepParams:
    targets: tuple[T.Vec3, ...]
    loop_targets: bool  # start again after the last target (soak)
    until_done: bool  # report done once every target is reached
    command_period_s: float  # simulated time between commands
    reach_tol_m: float
    settle_speed_mps: float
    settle_time_s: float  # simulated
    target_timeout_s: float  # simulated
    safe_stop_brakes: int  # braked periods of one axis between two deadline reports that stop safely
    safe_release_s: float  # wall time without a braked period (or a force over the limit) that ends the stop
    policy: policy.PolicyParams
    envelope: Envelope
    envelope_speed_margin: float  # own commands are refused above this fraction of the speed limit
    floor_miss: float | None = None  # the least miss rate this machine allows at the rate (marble doctor), if measured
    crowded: str = ""  # what a slow start adds when the arm's axis processes outnumber the cores (crowded_hint)
    stale_state_s: float = STALE_STATE_S  # a state observed this long after its stamp is not commanded from
    speed_envelope: Envelope = field(init=False)  # the envelope with that stricter speed limit

    def __post_init__(self) -> None:
        env = self.envelope
        object.__setattr__(self, "speed_envelope", dataclasses.replace(
            env, max_speed_mps=env.max_speed_mps * self.envelope_speed_margin))


@dataclass(frozen=True, slots=True)
class StepInputs:
    observed: T.PlantState | None  # the latest observed plant state (marble/<robot>/observe)
    invaders: T.Invaders | None
    deadline: T.DeadlineReport | None
    task: T.TaskCommand | None  # the client's task; None: the scenario's targets
    now_s: float  # wall clock, s since the epoch: the command's stamp
    monotonic_s: float  # steady wall clock, s: the safe stop's release timer


@dataclass(slots=True)
class SupervisorState:
    """What the supervisor remembers between steps. :func:`step` returns a new one and never changes the one it is
    given."""

    seq: int = 0  # of the last command
    last_cmd_t: float = -math.inf  # simulated time of the last command
    target_index: int = 0
    targets_reached: int = 0
    target_started_t: float = 0.0  # simulated
    settled_since: float | None = None  # simulated; None: not near and slow
    done: bool = False  # every target reached (until_done)
    safe_mode: bool = False
    safe_stops: int = 0
    last_brakes: tuple[int, ...] | None = None  # braked periods per axis in the previous deadline report
    last_cycles: int = 0  # its cycle count
    healthy_since: float = 0.0  # monotonic: the last braked period or force over the limit
    envelope_refusals: int = 0  # own commands replaced by a safe stop because they left the envelope
    refusing: bool = False
    safe_stop_lowered: int = 0  # safe stops whose invader hills were lowered or dropped to stay in the envelope
    lowering: bool = False
    mode: str = "starting"
    choice: dict[str, float] = field(default_factory=dict)  # the hold task's impedance per eigen-axis (health)
    judged_start: bool = False  # the loop's first seconds were compared with what the machine allows
    stale_states: int = 0  # due steps skipped: their state came too late (a link held it)
    stale: bool = False  # the last state was one of them (said once per run of them)


@dataclass(frozen=True, slots=True)
class StepOutput:
    command: T.ImpedanceCommand | None = None  # None: no command due
    bound_mps: float = 0.0  # the command's a-priori speed bound
    events: tuple[str, ...] = ()  # what to say, in order


NOTHING = StepOutput()
# t_s is n periods of the plant summed in floats: 20 ms after a command can read 0.019999999 s, and the command
# then waited for the next observed state (30 ms: 40 commands a second instead of 50)
TIME_EPS_S = 1e-6


def current_target(s: SupervisorState, task: T.TaskCommand | None, p: StepParams) -> T.Vec3:
    if task is not None:
        return task.target
    return p.targets[min(s.target_index, len(p.targets) - 1)]


def step(state: SupervisorState, inputs: StepInputs, p: StepParams) -> tuple[SupervisorState, StepOutput]:
    """One policy step: a command when ``command_period_s`` of simulated time has passed since the last."""
    st = inputs.observed
    if st is None:
        return state, NOTHING
    restarted = st.t_s < state.last_cmd_t  # a restarted plant: its clock starts again
    if not restarted and st.t_s - state.last_cmd_t < p.command_period_s - TIME_EPS_S:
        return state, NOTHING
    late_s = inputs.now_s - st.stamp_s
    if late_s > p.stale_state_s:  # the command in force expires (ttl_s) and the axes hold until a current state
        said = () if state.stale else (
            f"states come {late_s:.2f} s after their stamp (a link held them, or the plant's host's clock is "
            f"{late_s:.2f} s behind this one's): no command from a state older than {p.stale_state_s:g} s",)
        return dataclasses.replace(state, stale=True, stale_states=state.stale_states + 1), StepOutput(events=said)
    s = dataclasses.replace(state, last_cmd_t=st.t_s, stale=False)
    if restarted:
        s.target_started_t = st.t_s
    events: list[str] = []
    _check_start(s, inputs.deadline, p, events)
    _check_deadlines(s, inputs.deadline, inputs.monotonic_s, p, events)
    _check_interface_force(s, st, inputs.monotonic_s, p, events)
    if inputs.task is None:
        _advance_targets(s, st, p, events)
    cmd, bound = _command(s, st, inputs, p, events)
    return s, StepOutput(cmd, bound, tuple(events))


SAFE_STOP_SHARE = 0.4  # ... or this share of the periods between two reports, when that is fewer (low rates)
START_CYCLES = 2000  # the loop's first seconds: judged once this many cycles were stepped
SLOW_FACTOR = 10.0  # ... and found slow at this many times the machine's floor
SLOW_MISS = 0.01  # ... or, with no floor measured, above this miss rate


def slow_start(miss_rate: float, cycles: int, rate_hz: float, floor_miss: float | None,
               crowded: str = "") -> str | None:
    """What to say when the loop's first seconds miss far more deadlines than the machine allows (or than 1 %
    when that was not measured), or None. ``crowded``: :func:`crowded_hint`'s advice, if any."""
    if floor_miss is None:
        if miss_rate <= SLOW_MISS:
            return None
        return (f"the loop missed {100 * miss_rate:.2f} % of its first {cycles} cycles at {rate_hz:g} Hz: this machine "
                "may not hold the rate (marble doctor says which it holds; marble up --rate auto picks it; "
                f"--clock lockstep runs at any speed){crowded}")
    if miss_rate <= max(SLOW_FACTOR * floor_miss, SLOW_MISS):
        return None
    return (f"the loop missed {100 * miss_rate:.2f} % of its first {cycles} cycles at {rate_hz:g} Hz, "
            f"{miss_rate / max(floor_miss, 1e-6):.0f}x this machine's floor ({100 * floor_miss:.3f} % when measured): "
            f"the machine is busier now, or the rate too high for it (marble doctor; --rate auto){crowded}")


def crowded_hint(axes: int, axes_per_worker: int, cores: int | None) -> str:
    """Advice for a slow start when one process per axis gives more than two axis processes a core (measured on
    two cores: the paper's arm's three held 1 kHz, the Panda's seven saturated them and grouped as 4 + 3 held it),
    else ""."""
    if axes_per_worker != 1 or not cores or axes <= 2 * cores:
        return ""
    g = -(-axes // cores)
    return (f"; its {axes} axes run in {axes} processes on {cores} cores: --axes-per-worker {g} serves {g} axes a "
            "process")


def _check_start(s: SupervisorState, dl: T.DeadlineReport | None, p: StepParams, events: list[str]) -> None:
    if s.judged_start or dl is None or dl.cycles < START_CYCLES or dl.clock != "realtime":
        return
    s.judged_start = True
    if (warning := slow_start(dl.cycles_missed / dl.cycles, dl.cycles, dl.rate_hz, p.floor_miss,
                              p.crowded)) is not None:
        events.append(warning)


def _check_deadlines(s: SupervisorState, dl: T.DeadlineReport | None, mono_s: float, p: StepParams,
                     events: list[str]) -> None:
    if dl is None:
        return
    if s.last_brakes is not None:
        new_brakes = max(b - a for a, b in zip(s.last_brakes, dl.brake, strict=True))
        # a report covers a tenth of a second: 100 periods at 1 kHz, 12 at 125 Hz, where 20 could never be braked
        span = max(0, dl.cycles - s.last_cycles)
        threshold = min(p.safe_stop_brakes, max(1, math.ceil(SAFE_STOP_SHARE * span)))
        if new_brakes >= threshold and not s.safe_mode:
            s.safe_mode = True
            s.safe_stops += 1
            events.append(f"repeated deadline misses ({new_brakes} braked periods): safe stop")
        if new_brakes > 0:
            s.healthy_since = mono_s
        elif s.safe_mode and mono_s - s.healthy_since > p.safe_release_s:
            s.safe_mode = False
            events.append("axes healthy again: resuming")
    s.last_brakes, s.last_cycles = dl.brake, dl.cycles


def _check_interface_force(s: SupervisorState, st: T.PlantState, mono_s: float, p: StepParams,
                           events: list[str]) -> None:
    """Measured interface force above the envelope's limit: safe stop (released like a deadline one)."""
    fc = st.f_contact
    force = math.sqrt(fc[0] ** 2 + fc[1] ** 2 + fc[2] ** 2)
    limit = p.envelope.max_interface_force_n
    if force <= limit:
        return
    s.healthy_since = mono_s
    if not s.safe_mode:
        s.safe_mode = True
        s.safe_stops += 1
        events.append(f"interface force {force:.1f} N > {limit} N: safe stop")


def _advance_targets(s: SupervisorState, st: T.PlantState, p: StepParams, events: list[str]) -> None:
    if s.target_index >= len(p.targets):
        return
    target = p.targets[s.target_index]
    near = math.dist(st.x, target) < p.reach_tol_m
    slow = math.sqrt(sum(v * v for v in st.v)) < p.settle_speed_mps
    if near and slow:
        s.settled_since = st.t_s if s.settled_since is None else s.settled_since
        if st.t_s - s.settled_since >= p.settle_time_s:
            s.targets_reached += 1
            _next_target(s, st.t_s, p)
    else:
        s.settled_since = None
        if st.t_s - s.target_started_t > p.target_timeout_s:
            events.append(f"target {s.target_index + 1} not reached in {p.target_timeout_s} s; moving on")
            _next_target(s, st.t_s, p)


def _next_target(s: SupervisorState, t_s: float, p: StepParams) -> None:
    s.target_index += 1
    s.settled_since = None
    s.target_started_t = t_s
    if s.target_index >= len(p.targets):
        if p.loop_targets:
            s.target_index = 0
        elif p.until_done:
            s.done = True


def _command(s: SupervisorState, st: T.PlantState, inputs: StepInputs, p: StepParams,
             events: list[str]) -> tuple[T.ImpedanceCommand, float]:
    q, qd = np.asarray(st.q), np.asarray(st.qd)
    pp = p.policy
    s.seq += 1
    now = inputs.now_s
    invaders = list(inputs.invaders.invaders) if inputs.invaders is not None else []
    task = inputs.task
    if s.safe_mode:
        s.mode = "safe_stop"
        return _safe_stop(s, st, invaders, q, qd, now, p, events)
    hold = None
    if task is not None and task.kind == "hold":
        assert task.force_tol_n is not None and task.position_tol_m is not None  # check_task at decode
        hold = policy.hold_command(
            s.seq, now, task.target, q, qd, task.force_tol_n, task.position_tol_m, task.velocity_tol_mps, pp
        )
        if not _fits(*hold, now, p):  # too far for the hold's spring within the envelope: reach there first
            hold = None
    if hold is not None:
        cmd, bound = hold
        s.choice = policy.describe_choice(cmd, q, pp)
        s.mode = "hold"
    elif task is not None and task.kind == "hold":
        cmd, bound = policy.reach_command(s.seq, now, task.target, invaders, q, qd, pp, label="reach, then hold",
                                          speed_cap_mps=p.speed_envelope.max_speed_mps)
        s.mode = "hold (reaching the target first)"
    else:
        damping = None
        if task is not None and task.kind in ("manipulate", "transport"):
            damping = policy.static_rule_damping(task)
        cmd, bound = policy.reach_command(s.seq, now, current_target(s, task, p), invaders, q, qd, pp, damping,
                                          label=f"reach target {s.target_index + 1}",
                                          speed_cap_mps=p.speed_envelope.max_speed_mps)
        s.mode = "reach"
    if _within_envelope(s, cmd, bound, now, p, events):
        return cmd, bound
    s.mode = "safe_stop (envelope)"
    return _safe_stop(s, st, invaders, q, qd, now, p, events)


def _fits(cmd: T.ImpedanceCommand, bound: float, now: float, p: StepParams) -> bool:
    """Would the first line of the envelope let ``cmd`` out? (No counting, no saying: a plan's question.)"""
    try:
        _check(cmd, bound, now, p)
    except Rejected:
        return False
    return True


def _check(cmd: T.ImpedanceCommand, bound: float, now: float, p: StepParams) -> None:
    check_impedance(cmd, p.envelope, now, p.policy.kin)
    check_speed_bound(cmd, bound, p.speed_envelope)


def _within_envelope(s: SupervisorState, cmd: T.ImpedanceCommand, bound: float, now: float, p: StepParams,
                     events: list[str]) -> bool:
    """First line of the safety envelope: what fails here the axis workers would refuse."""
    try:
        _check(cmd, bound, now, p)
    except Rejected as exc:
        s.envelope_refusals += 1
        if not s.refusing:
            events.append(f"own command outside the envelope, safe stop instead: {exc}")
        s.refusing = True
        return False
    s.refusing = False
    return True


def _safe_stop(s: SupervisorState, st: T.PlantState, invaders: list[T.Invader], q: np.ndarray, qd: np.ndarray,
               now: float, p: StepParams, events: list[str]) -> tuple[T.ImpedanceCommand, float]:
    """The safe stop and its energy bound, within the first line's speed limit like any own command: where the
    invaders' hills would allow too much, they are lowered (or dropped) and that is counted and said."""
    pp = p.policy
    limit = p.speed_envelope.max_speed_mps
    cmd, bound, lowered = policy.bounded_safe_stop(s.seq, now, st.x, q, qd, pp, invaders, limit)
    why = f"its hills would allow more than {limit:.3f} m/s"
    try:
        check_impedance(cmd, p.envelope, now, pp.kin)
    except Rejected as exc:  # e.g. hills taller than the envelope allows: damping alone always passes
        cmd = msgspec.structs.replace(cmd, fields=[])
        bound, lowered, why = policy.command_bound(cmd, q, qd, pp), True, str(exc)
    if lowered:
        s.safe_stop_lowered += 1
        if not s.lowering:
            kept = "hills lowered" if cmd.fields else "without hills"
            events.append(f"safe stop {kept} ({why}); its bound is {bound:.3f} m/s")
    s.lowering = lowered
    return cmd, bound
