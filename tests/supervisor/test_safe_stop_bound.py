"""The safe stop keeps the invaders' hills, and its own energy bound is checked like every other own command:
an end-point inside a hill starts with that hill's potential, which the bound counts as speed it may gain."""

from __future__ import annotations

import time

import numpy as np
from testkit import SupervisorOnBus, arm_state

from marble.core import arm
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.messages.validate import Envelope, check_speed_bound
from marble.services.supervisor import policy

P = policy.PolicyParams()
CONTACT = (0.0, 0.0, 200.0)  # above the 150 N interface force limit: the supervisor stops safely


def invader_at(position: T.Vec3) -> T.Invader:
    return T.Invader(id=3, position=position, velocity=(0.0, 0.0, 0.0), radius=0.06)


def safe_stop_near(position_of_invader: T.Vec3 | None, env: Envelope):  # type: ignore[no-untyped-def]
    """The supervisor's command after a contact force above the limit, with one invader (if given)."""
    s = SupervisorOnBus(envelope=env)
    try:
        st = arm_state(0, f_contact=CONTACT)
        where = st.x if position_of_invader is None else position_of_invader
        s.peer.publisher(keys.invaders("arm1")).put(encode(T.Invaders(seq=1, stamp_s=time.time(),
                                                                      invaders=[invader_at(where)])))
        s.observe.put(encode(st))
        s.sup.command()
        assert s.sup.safe_mode and s.commands[-1].label == "safe stop", s.commands[-1:]
        return s.commands[-1], st, s.sup.safe_stop_lowered, s.sup.monitor.max_bound
    finally:
        s.close()


def bound_of(cmd: T.ImpedanceCommand, st: T.PlantState) -> float:
    return policy.command_bound(cmd, np.asarray(st.q), np.asarray(st.qd), P)


def test_safe_stop_with_the_end_point_inside_an_invaders_hill_lowers_the_hill_to_stay_within_the_speed_limit():
    env = Envelope(max_speed_mps=1.5)  # the first line refuses above 0.95 x 1.5 = 1.425 m/s
    st = arm_state(0)
    inv = [invader_at(st.x)]
    full = policy.safe_stop_command(1, time.time(), st.x, P, inv, 0.0)
    assert bound_of(full, st) > 1.5, "precondition: the stop with its full hill would be refused by the axes"
    cmd, st, lowered, monitored = safe_stop_near(None, env)
    bound = bound_of(cmd, st)
    check_speed_bound(cmd, bound, env)  # what the axes check: it passes
    assert bound <= 0.95 * 1.5, f"the safe stop's own bound {bound:.3f} m/s is within the first line's limit"
    assert monitored == bound, "the supervisor watches the states against this bound"
    assert len(cmd.fields) == 1 and isinstance(cmd.fields[0], T.Hill), cmd.fields
    hill = cmd.fields[0]
    assert 0.0 < hill.height < full.fields[0].height, "the hill is lowered, not dropped: it still pushes outwards"  # type: ignore[union-attr]
    assert bound > 0.9 * 0.95 * 1.5, f"lowered only as far as needed ({bound:.3f} m/s)"
    assert lowered == 1, "the lowered safe stop is counted (health figure and report: safe_stop_lowered)"


def test_safe_stop_away_from_the_invaders_keeps_their_hills_as_they_are():
    st = arm_state(0)
    far = (st.x[0], st.x[1] - 0.5, st.x[2])
    cmd, st, lowered, _ = safe_stop_near(far, Envelope())
    assert cmd.fields == policy.hills_for([invader_at(far)], 0.0, P), "the invader's hill stays in force unchanged"
    assert lowered == 0


def test_safe_stop_drops_the_hills_when_the_arm_alone_is_near_the_speed_limit():
    qd = (0.0, 0.0, 1.0)  # sliding out at 1 m/s
    st = arm_state(0, qd=qd)
    q = np.asarray(st.q)
    alone = float(np.sqrt(2.0 * arm.kinetic_energy(q, np.asarray(qd), P.arm) / arm.min_end_point_mass(P.arm)))
    cmd, bound, lowered = policy.bounded_safe_stop(1, time.time(), st.x, q, np.asarray(qd), P,
                                                   [invader_at(st.x)], limit_mps=alone * 1.005)
    assert lowered and cmd.fields == [], "no room left for any hill: damping only"
    assert abs(bound - alone) < 1e-9, f"the damping-only stop's bound is the arm's kinetic energy alone ({bound})"
