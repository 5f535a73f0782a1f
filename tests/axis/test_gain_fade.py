"""A new command's gains and fields take over in a first-order filter (a few periods), not in one tick: switching
from a reach to a hold at an offset gives no effort step larger than the filter's share of the full change. And
the energy bounds the fade along the way: its share grows no faster than keeps the arm's energy under the larger
of the two commands' at the fade's start."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from marble import robot
from marble.core import rotation, scalar
from marble.core.arm import ArmParams
from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.robot.arm import arm_model, speed_bound
from marble.runtime.bus import Sample
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.axis import FADE_ALPHA, AxisConfig, AxisWorker
from marble.services.axis.step import (
    FADE_DONE,
    FADE_PERIODS,
    AxisOutput,
    AxisParams,
    compile_command,
    effort_change,
    fade_in,
    fade_step,
    pose_potential,
    step,
)
from marble.services.plant.model import ArmPlant, default_q0

Q, QD = (0.2, 0.35, 0.65), (0.0, 0.0, 0.0)
FILTER_PERIODS = math.ceil(FADE_PERIODS * math.log(1.0 / (1.0 - FADE_DONE)))  # 1 - exp(-n / 5) >= 0.99: 24
REACH = T.ImpedanceCommand(seq=1, stamp_s=0.0, ttl_s=10.0, x0=(0.6, 0.0, 0.7),
                           damping=((20.0, 0, 0), (0, 20.0, 0), (0, 0, 20.0)),
                           fields=[T.Valley(centre=(0.6, 0.0, 0.7), k=300.0, fmax=15.0)])
HOLD = T.ImpedanceCommand(seq=2, stamp_s=0.0, ttl_s=10.0, x0=(0.55, 0.1, 0.75),  # 0.1 m and more from x
                          stiffness=((2000.0, 0, 0), (0, 2000.0, 0), (0, 0, 2000.0)),
                          damping=((90.0, 0, 0), (0, 90.0, 0), (0, 0, 90.0)))


def test_switching_from_reach_to_hold_steps_the_effort_by_no_more_than_the_filter_allows():
    for axis in range(3):
        p = AxisParams(axis=axis)
        reach, hold = compile_command(REACH, 0.0, p), compile_command(HOLD, 0.0, p)
        tau_reach, tau_hold = step(reach, Q, QD, 0.0, p).tau, step(hold, Q, QD, 0.0, p).tau
        jump = abs(tau_hold - tau_reach)
        assert jump > 5.0, f"axis {axis}: the hold alone would step the effort by {jump:.1f}"
        active, last, taus = fade_in(hold, reach), tau_reach, []
        for _ in range(int(8 * FADE_PERIODS)):
            out = step(active, Q, QD, 0.0, p)
            tau = out.tau
            assert abs(tau - last) <= FADE_ALPHA * jump * (1 + 1e-9), f"axis {axis}: a step of {tau - last:.2f}"
            taus.append(tau)
            last, (active, _) = tau, fade_step(active, FADE_ALPHA, out, Q, QD, p.kin, 0.0)
        assert taus[0] == tau_reach, "at the switch the effort is still the reach's"
        assert active.previous is None and abs(taus[-1] - tau_hold) < 1e-2 * jump, "then the hold's alone"
        assert math.isclose(FADE_ALPHA, 1 - math.exp(-1 / FADE_PERIODS))


def test_a_re_sent_command_refreshes_its_time_to_live_without_starting_a_fade():
    p = AxisParams(axis=1)
    hold = compile_command(HOLD, 0.0, p)
    again = fade_in(compile_command(HOLD, 5.0, p), hold)
    assert again.previous is None and again.weight == 1.0 and again.expires_at_s == 15.0


def test_commands_arriving_faster_than_the_fade_keep_at_most_three_fading():
    p = AxisParams(axis=1)
    active = compile_command(REACH, 0.0, p)
    for seq in range(2, 10):
        active = fade_in(compile_command(T.ImpedanceCommand(**{**{f: getattr(HOLD, f) for f in HOLD.__struct_fields__},
                                                             "seq": seq}), 0.0, p), active)
        depth, c = 0, active
        while c.previous is not None:
            depth, c = depth + 1, c.previous
        assert depth <= 3
        assert math.isfinite(step(active, Q, QD, 0.0, p).tau), "a mix of finite efforts"


def run_fade(damping: float, blind: bool = False, ms: int = 300,
             ceiling: float = 0.0) -> tuple[np.ndarray, np.ndarray, list[float], float]:
    """The R-R-P plant closed by its three axes, moving (1.4 J of kinetic energy) under a damping-only command
    when a stiff spring takes over whose centre lies 3 cm behind the end-point: the farther the arm goes, the
    higher the new potential, so a share that grows there pumps energy in. Per period: the kinetic energy, the
    mix's ``H = T + w V_new + (1 - w) V_old`` (computed here from the spring's formula), ``w``; and the ceiling
    the axes set. ``blind``: the filter alone (the fade told no rise of the potential). ``ceiling``: the one the
    axes are given (a worker gives the speed limit's energy; 0: the larger of the two commands' at the fade's
    start, the tightest)."""
    kin = arm_model("rrp")
    q0, qd0 = np.array(default_q0(robot.describe("rrp"))), np.array([0.8, -0.8, 0.5])
    plant = ArmPlant(period_s=1e-3, q0=q0, qd0=qd0, description=robot.describe("rrp"))
    x0, v0 = np.array(kin.fk(tuple(q0))), np.array(kin.tick(tuple(q0), tuple(qd0), 0)[1])
    centre = x0 - 0.03 * v0 / np.linalg.norm(v0)
    eye = lambda a: ((a, 0.0, 0.0), (0.0, a, 0.0), (0.0, 0.0, a))  # noqa: E731
    free = T.ImpedanceCommand(seq=1, stamp_s=0.0, ttl_s=1e9, x0=tuple(x0), damping=eye(damping))
    spring = T.ImpedanceCommand(seq=2, stamp_s=0.0, ttl_s=1e9, x0=tuple(float(c) for c in centre),
                                stiffness=eye(3000.0), damping=eye(damping))
    params = [AxisParams(axis=i) for i in range(3)]
    active = [fade_in(compile_command(spring, 0.0, p), compile_command(free, 0.0, p)) for p in params]
    kinetic, energy, weights, cap = [], [], [], math.nan
    for _ in range(ms):
        q, qd = tuple(plant.q.tolist()), tuple(plant.qd.tolist())
        w = active[0].weight
        v_new = 0.5 * 3000.0 * float(np.sum((np.array(kin.fk(q)) - centre) ** 2))
        kinetic.append(kin.kinetic_energy(q, qd))
        energy.append(kinetic[-1] + w * v_new + plant.limit_energy())
        weights.append(w)
        outs = [step(a, q, qd, 0.0, p) for a, p in zip(active, params, strict=True)]
        for i, (a, out, p) in enumerate(zip(active, outs, params, strict=True)):
            if a.previous is not None:
                active[i] = fade_step(a, FADE_ALPHA, replace(out, rise_j=0.0) if blind else out, q, qd, p.kin,
                                      ceiling)[0]
        if math.isnan(cap) and active[0].energy_cap_j is not None:
            cap = active[0].energy_cap_j
        assert len({a.weight for a in active}) == 1, "every axis computes the same share from the same state"
        plant.step([o.tau for o in outs])
    return np.array(kinetic), np.array(energy), weights, cap


def test_a_fade_never_raises_the_arms_energy_above_the_larger_of_the_two_commands_at_its_start():
    """Hence the arm never moves faster than the larger of the two commands' speed bounds there, which both were
    accepted under. The filter alone, in the same scene, pumps ~15 % in. (The damping, 3 N s/m, is above what the
    spring's zero-order hold at 1 ms takes away, ``k h / 2 = 1.5``: between two periods the arm is passive.)"""
    kinetic, energy, _, cap = run_fade(damping=3.0)
    assert math.isclose(cap, kinetic[0] + 0.5 * 3000.0 * 0.03**2, rel_tol=1e-6), "the ceiling: T + max(V_new, V_old)"
    assert energy.max() <= cap * 1.002, f"energy {energy.max():.4f} J over the ceiling {cap:.4f} J"
    assert kinetic.max() <= cap
    _, blind_energy, _, _ = run_fade(damping=3.0, blind=True)
    assert blind_energy.max() > 1.1 * cap, "the filter alone pumps energy in here"


def test_a_fade_held_by_the_energy_goes_on_as_the_damping_takes_it_out():
    _, _, weights, _ = run_fade(damping=3.0)
    filter_alone = [1.0 - (1.0 - FADE_ALPHA) ** i for i in range(len(weights))]
    held = [i for i, (w, f) in enumerate(zip(weights, filter_alone, strict=True)) if w < 1.0 and w < f - 1e-9]
    assert held and held[0] < FILTER_PERIODS, "the energy held the share back where the filter alone grew it"
    assert 1.0 in weights, "... and it came in alone within 0.3 s"


def test_the_fade_counts_every_potential_the_energy_bound_counts():
    """Links' hills, the orientation spring and the posture too (a Panda with whole-arm avoidance): the mix's
    ``stored_j`` and ``rise_j`` are the speed bound's energies of the two commands, less the kinetic energy."""
    kin = arm_model("panda")
    q = tuple(float(v) + 0.1 for v in default_q0(robot.describe("panda")))
    qd = tuple(0.1 * (i - 3) for i in range(7))
    x = kin.fk(q)
    elbow = kin.points(q)[4]
    hills = [T.Hill(centre=tuple(float(c) + 0.05 for c in elbow), height=3.0, range=0.2, id=1)]
    near = T.ImpedanceCommand(seq=1, stamp_s=0.0, ttl_s=1e9, x0=x,
                              stiffness=((200.0, 0, 0), (0, 200.0, 0), (0, 0, 200.0)),
                              damping=((20.0, 0, 0), (0, 20.0, 0), (0, 0, 20.0)), fields=hills)
    posed = T.ImpedanceCommand(seq=2, stamp_s=0.0, ttl_s=1e9, x0=tuple(c + 0.05 for c in x),
                               damping=((20.0, 0, 0), (0, 20.0, 0), (0, 0, 20.0)),
                               fields=[T.Valley(centre=tuple(c + 0.05 for c in x), k=300.0, fmax=20.0), *hills,
                                       T.Uniform(force=(0.0, 0.0, -5.0))],
                               orientation=(0.0, 0.0, 0.0, 1.0), rot_stiffness=((5.0, 0, 0), (0, 5.0, 0), (0, 0, 5.0)),
                               posture=tuple(v - 0.2 for v in q), posture_stiffness=4.0)
    m = kin.min_end_point_mass()
    p = AxisParams(axis=2, model="panda")
    old, new = compile_command(near, 0.0, p), compile_command(posed, 0.0, p)

    def stored(c):
        return 0.5 * m * speed_bound(c.field, q, qd, kin, m, pose_potential(c.pose, q, kin)) ** 2 \
            - kin.kinetic_energy(q, qd)

    assert kin.link_hill_efforts(q, old.field.hills, 0)[1] > 0.1, "the hill is on the links"
    out = step(replace(fade_in(new, old), weight=0.3), q, qd, 0.0, p)
    assert math.isclose(out.stored_j, 0.3 * stored(new) + 0.7 * stored(old), rel_tol=1e-9)
    assert math.isclose(out.rise_j, stored(new) - stored(old), rel_tol=1e-9)


def test_a_fade_well_under_the_speed_limits_energy_is_the_filter_alone():
    """The axes' ceiling is the speed limit's energy: a fade is held only near it (an outside force working on
    the arm, a hand or noise, does not hold it for good)."""
    _, energy, weights, _ = run_fade(damping=3.0)
    _, _, free, cap = run_fade(damping=3.0, ceiling=2.0 * energy[0] + 2.0)
    assert cap == 2.0 * energy[0] + 2.0
    assert free.index(1.0) == FILTER_PERIODS < weights.index(1.0), "in force alone after the filter's periods"


def _workers(n: int = 3) -> list[tuple[AxisWorker, ServiceShell]]:
    out = []
    for i in range(n):
        shell = ServiceShell(CommonConfig(), f"axis{i}", MemoryNetwork().bus())
        out.append((AxisWorker(AxisConfig(axis=i), shell), shell))
    return out


def _sample(msg: T.PlantState | T.ImpedanceCommand, key: str) -> Sample:
    return Sample(key, encode(msg), "application/msgpack", None)


def _spring_at(seq: int, x0: tuple[float, float, float]) -> T.ImpedanceCommand:
    return T.ImpedanceCommand(seq=seq, stamp_s=time.time(), ttl_s=1.0, x0=x0,
                              stiffness=((300.0, 0, 0), (0, 300.0, 0), (0, 0, 300.0)),
                              damping=((20.0, 0, 0), (0, 20.0, 0), (0, 0, 20.0)))


X_AT_Q, _, _JAC = scalar.kinematics(Q, QD, ArmParams())


def _state(w: AxisWorker, shell: ServiceShell, seq: int) -> None:
    """The arm at rest at ``Q`` (state ``seq``), answered by ``w``."""
    w.on_state(_sample(T.PlantState(seq=seq, t_s=seq * 1e-3, stamp_s=time.time(), q=Q, qd=QD, x=X_AT_Q,
                                    v=(0, 0, 0), f_contact=(0, 0, 0), f_ext=(0, 0, 0), cmd_seq=-1, tau=(0, 0, 0)),
                       keys.state(shell.robot)))


def _re_command(offset_m: float) -> list[tuple[AxisWorker, ServiceShell]]:
    """Three axis workers of the R-R-P arm at rest at ``Q``, a spring at the end-point, then the same spring
    moved ``offset_m`` along the arm's radius: a step of the slide's effort (``k * offset``) and of no other."""
    radial = _JAC[2]  # the slide's column: the unit radius, orthogonal to the two turning axes' columns
    workers = _workers()
    for w, shell in workers:
        _state(w, shell, 1)
        _state(w, shell, 2)  # two states: the period is known
        w.take_command(_sample(_spring_at(1, X_AT_Q), keys.impedance(shell.robot)))
        _state(w, shell, 3)  # the spring in force
        moved = tuple(a + offset_m * b for a, b in zip(X_AT_Q, radial, strict=True))
        w.take_command(_sample(_spring_at(2, moved), keys.impedance(shell.robot)))  # type: ignore[arg-type]
        assert w.active is not None and w.active.seq == 2, "the second command is taken"
    return workers


def test_a_re_command_that_steps_one_axis_effort_fades_in_on_every_axis_alike():
    """The moved spring steps the slide's effort by 6 N (3 % of its limit) and neither turning axis's: every axis
    fades it in with the same share, so the arm mixes the two impedances as one (before, each axis judged its own
    step and the turning axes took the new spring at once while the slide faded it in)."""
    workers = _re_command(0.02)
    assert all(w.active.previous is not None for w, _ in workers), "every axis fades it in"  # type: ignore[union-attr]
    for seq in range(4, 9):  # five periods of the fade
        for w, shell in workers:
            _state(w, shell, seq)
        weights = {w.active.weight for w, _ in workers}  # type: ignore[union-attr]
        assert len(weights) == 1 and 0.0 < weights.pop() < 1.0, "every axis gives it the same share, on its way"


def test_a_re_command_that_steps_no_axis_effort_by_one_percent_comes_in_at_once_on_every_axis():
    workers = _re_command(0.002)  # 0.6 N at the slide: 0.3 % of its limit
    assert all(w.active.previous is None for w, _ in workers), "at once on every axis"  # type: ignore[union-attr]


def test_every_axis_effort_from_one_pass_is_what_each_axis_own_step_gives_it():
    """What every axis judges a new command by (:func:`effort_change`) is each axis's own effort: a pose command
    with a posture and an invader's hill on the links, fading in over another whose hill is elsewhere, on the
    Panda, moving (the links' hills of the two enter as one pass, the older's negated). (And a mix's tick, its
    commands on one pass, is the mix of their ticks.)"""
    r = robot.load("panda")
    q = tuple((np.array(default_q0(r.description)) + 0.1).tolist())
    qd = tuple(np.linspace(-0.4, 0.4, r.n).tolist())
    x, rot = r.pose(np.array(q))
    elbow = r.joint_origins(np.array(q))[4]
    eye = np.eye(3)

    def pose(seq: int, dx: float, k_p: float, hill_h: float, hill_dy: float) -> T.ImpedanceCommand:
        m = lambda a: tuple(tuple(float(v) for v in row) for row in a)  # noqa: E731
        return T.ImpedanceCommand(
            seq=seq, stamp_s=0.0, ttl_s=1e9, x0=(float(x[0]) + dx, float(x[1]), float(x[2])),
            stiffness=m(eye * 300.0), damping=m(eye * 30.0), orientation=rotation.quaternion(m(rot)),
            rot_stiffness=m(eye * 10.0), rot_damping=m(eye * 0.5), posture=tuple(v + 0.05 for v in q),
            posture_stiffness=k_p, posture_damping=0.3,
            fields=[T.Hill(centre=tuple(float(v) for v in elbow + np.array([0.0, hill_dy, 0.0])), height=hill_h,
                           range=0.1)])

    params = [AxisParams(axis=i, model="panda") for i in range(r.n)]
    old, new = (compile_command(pose(1, 0.0, 10.0, 4.0, 0.12), 0.0, params[0]),
                compile_command(pose(2, 0.03, 20.0, 2.5, 0.10), 0.0, params[0]))  # the invader moved
    mid = replace(fade_in(new, old), weight=0.3)
    assert effort_change(new, old, q, qd, 0.0, params[0]) > 0.001, "the two commands differ"
    for p in params:  # the mix's two commands on one pass of the kinematics: each on a pass of its own
        mixed = 0.3 * step(new, q, qd, 0.0, p).tau + 0.7 * step(old, q, qd, 0.0, p).tau
        assert math.isclose(step(mid, q, qd, 0.0, p).tau, mixed, rel_tol=1e-9, abs_tol=1e-12)
    moved = compile_command(pose(3, 0.0, 10.0, 2.5, 0.10), 0.0, params[0])  # only the hill differs from old's
    for a, b in ((mid, old), (new, mid), (moved, old), (replace(fade_in(moved, old), weight=0.3), old)):
        each = [step(a, q, qd, 0.0, p).tau - step(b, q, qd, 0.0, p).tau for p in params]
        largest = max(abs(d) / lim for d, lim in zip(each, r.effort_limit, strict=True))
        assert largest > 1e-4
        for p in params:  # every axis computes the same
            assert math.isclose(effort_change(a, b, q, qd, 0.0, p), largest, rel_tol=1e-9, abs_tol=1e-12)


def test_the_last_step_of_a_fade_comes_only_as_far_as_the_energy_allows():
    """From FADE_DONE on the rest of the share comes at once, and that step is bounded like any other: near the
    ceiling the fade waits instead of completing over it."""
    p = AxisParams(axis=1)
    near_end = replace(fade_in(compile_command(HOLD, 0.0, p), compile_command(REACH, 0.0, p)), weight=0.988)
    assert near_end.weight + FADE_ALPHA * (1.0 - near_end.weight) >= FADE_DONE, "the filter would complete it"
    stored, rise, room = 3.0, 1.0, 0.005  # at rest: H = stored; the rest of the share would add 0.012 J, and
    # the room takes the share past FADE_DONE (0.993), not to 1
    out = AxisOutput(tau=0.0, holding=False, cmd_seq=2, force_world=(0.0, 0.0, 0.0), stored_j=stored, rise_j=rise)
    held_back, held = fade_step(replace(near_end, energy_cap_j=stored + room), FADE_ALPHA, out, Q, QD, p.kin, 0.0)
    assert held and held_back.previous is not None, "not in force alone yet"
    assert (held_back.weight - near_end.weight) * rise <= room * (1 + 1e-9), "the share grew only as far as the room"
    done, held = fade_step(replace(near_end, energy_cap_j=stored + 1.0), FADE_ALPHA, out, Q, QD, p.kin, 0.0)
    assert not held and done.previous is None and done.weight == 1.0, "with room, in force alone"
