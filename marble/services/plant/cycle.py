"""One period of the plant as a pure step: what each axis gets for one period, and the command that is in force.

    actions = close_cycle(state, arrived, cmd_seqs, q, qd, params)

The shell (:class:`marble.services.plant.service.PlantLoop`) gathers the efforts that answer state k. It calls this
once when cycle k closes, applies ``state.tau`` to the plant for one period, and reports ``state.tau`` and
``state.cmd_seq`` in state k+1. No bus, no clock, no threads and no Exudyn here: a test drives it with plain numbers.

The fallback rule lives here and nowhere else. Per axis i, per period:

- an effort arrived: apply it (``misses_i = 0``);
- none arrived, for up to ``reuse`` periods in a row: apply the effort in force again (*reuse*);
- none for longer: *brake*, ``tau_i = -b_i qd_i + g_i(q)``, a damped stop that holds the arm's weight, until the
  axis answers again;
- a non-finite value is never applied: 0 instead.

A period echoes the command its efforts applied: the smallest ``cmd_seq`` of the three when all three arrived, -1
(no command) when any axis had a fallback. A reused or braked effort belongs to no command, and the supervisor judges
each state by the energy bound of the command it echoes.

The state is mutable and updated in place, like a discrete update that writes into Drake's Context. At 1 kHz, a new
frozen state each period would be an allocation on the real-time path. A complete period (the common case) builds
one tuple, the efforts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from marble.robot.arm import ArmModel

Action = Literal["effort", "reuse", "brake"]
Actions = tuple[Action, ...]  # one per axis
ALL_EFFORT: Actions = ("effort", "effort", "effort")  # the 3-axis arm's common case
_ALL_EFFORT: dict[int, Actions] = {3: ALL_EFFORT}


@dataclass(frozen=True, slots=True)
class CycleParams:
    brake_damping: tuple[float, ...]  # b_i per axis: N m s/rad (revolute), N s/m (prismatic)
    reuse: int  # periods in a row that a missing effort is reused before the axis is braked
    arm: ArmModel  # for g(q), the weight the brake holds


@dataclass(slots=True)
class CycleState:
    """What one period hands on to the next. :func:`close_cycle` updates it in place."""

    n: int = 3  # axes
    tau: tuple[float, ...] = ()  # the efforts in force: applied over the period just closed (a reuse repeats them)
    cmd_seq: int = -1  # the command in force in them; -1 if one was a fallback
    misses: list[int] = field(default_factory=list)  # per axis: periods in a row without an effort

    def __post_init__(self) -> None:
        self.tau = self.tau or (0.0,) * self.n
        self.misses = self.misses or [0] * self.n


def all_effort(n: int) -> Actions:
    """Every one of ``n`` axes answered: the one tuple :func:`close_cycle` returns for it (the deadline monitor
    knows the common case by its identity)."""
    done = _ALL_EFFORT.get(n)
    if done is None:
        effort: Action = "effort"
        done = _ALL_EFFORT[n] = (effort,) * n
    return done


def close_cycle(state: CycleState, arrived: Sequence[float | None], cmd_seqs: Sequence[int], q: tuple[float, ...],
                qd: Sequence[float], params: CycleParams) -> Actions:
    """Close one period: set ``state.tau`` and ``state.cmd_seq``; return what each axis got.

    ``arrived[i]`` is axis i's effort for this period (None: it did not arrive in time), ``cmd_seqs[i]`` the command
    it applied (read only when all arrived). ``q`` and ``qd`` are the state the efforts answer; only a brake reads
    them.
    """
    misses = state.misses
    n = len(misses)
    if None not in arrived:  # all on time (the common case): no fallback
        for i in range(n):
            misses[i] = 0
        state.tau = tuple(a if a is not None and math.isfinite(a) else 0.0 for a in arrived)
        state.cmd_seq = min(cmd_seqs)
        return all_effort(n)
    tau = [0.0] * n
    actions: list[Action] = ["effort"] * n
    for i in range(n):
        value = arrived[i]
        if value is not None:
            misses[i] = 0
        else:
            misses[i] += 1
            if misses[i] <= params.reuse:
                value = state.tau[i]
                actions[i] = "reuse"
            else:
                value = -params.brake_damping[i] * qd[i] + params.arm.gravity_effort(q, i)
                actions[i] = "brake"
        tau[i] = value if math.isfinite(value) else 0.0
    state.tau = tuple(tau)
    state.cmd_seq = -1
    return tuple(actions)
