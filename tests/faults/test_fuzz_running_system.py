"""Fuzz the running system: thousands of generated and mutated messages at every input key of ``marble up``.

A test peer publishes hypothesis-generated messages, random bytes and mutated golden vectors (schemas/vectors/)
on every key some service reads:

| key | read by (who must report a bad message) |
|---|---|
| command/impedance | axis0, axis1, axis2 |
| command/task | supervisor |
| state | axis0, axis1, axis2 |
| effort/0, effort/1, effort/2 | plant |
| invaders | supervisor |
| observe | supervisor, perception |
| deadline, error | supervisor |

On the keys an outside client may legitimately use (impedance, task, invaders) it sends valid and invalid
messages; on the loop's own keys only invalid ones (a valid message there is a spoof: access control's job).
Each receiver's verdict is predicted with the receiver's own decoder and checks (the oracle), so:

* zero crashes: no restart, no traceback, a clean exit;
* zero invalid commands applied: the axes acknowledge (health) and apply (efforts) only valid seqs;
* the plant's state stays finite throughout;
* the error reports per (service, key) match what was sent, and ``marble up``'s report sums every service's.
"""

from __future__ import annotations

import itertools
import json
import math
import random
import re
import time
from collections import Counter
from dataclasses import dataclass, field

import msgpack
import msgspec
import pytest
import zenoh
from faultkit import MARK, ROBOT, ROOT, LooseState, MarbleUp, Recording, eventually, tap
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from marble.core import arm
from marble.core import scalar as core_scalar
from marble.core.scalar import speed_bound
from marble.messages import keys
from marble.messages import types as T
from marble.messages.boundary import Boundary, HotDecoder
from marble.messages.codec import JSON, MSGPACK, Decoder
from marble.messages.convert import to_field
from marble.messages.validate import (
    Envelope,
    Rejected,
    check_impedance,
    check_invaders,
    check_speed_bound,
    check_task,
    speed_limit,
)
from marble.services.axis import STALE_AFTER_TTL_S

pytestmark = pytest.mark.integration

ENV = Envelope()
ARM = arm.ArmParams()
M_MIN = arm.min_end_point_mass(ARM)
AXES = ("axis0", "axis1", "axis2")
SERVICES = (*AXES, "plant", "perception", "supervisor")

IMPEDANCE, TASK, STATE, INVADERS, OBSERVE = (keys.impedance(ROBOT), keys.task(ROBOT), keys.state(ROBOT),
                                             keys.invaders(ROBOT), keys.observe(ROBOT))
DEADLINE, ERROR = keys.deadline(ROBOT), keys.error(ROBOT)
EFFORTS = tuple(keys.effort(ROBOT, i) for i in range(3))
READERS: dict[str, tuple[str, ...]] = {
    IMPEDANCE: AXES, TASK: ("supervisor",), STATE: AXES, **{k: ("plant",) for k in EFFORTS},
    INVADERS: ("supervisor",), OBSERVE: ("supervisor", "perception"), DEADLINE: ("supervisor",),
    ERROR: ("supervisor",),
}
OPEN_KEYS = (IMPEDANCE, TASK, INVADERS)  # where an outside client may publish valid messages too
MESSAGE_OF = {IMPEDANCE: "impedance_command", TASK: "task_command", STATE: "plant_state", OBSERVE: "plant_state",
              INVADERS: "invaders", DEADLINE: "deadline_report", ERROR: "error_report",
              **{k: "axis_effort" for k in EFFORTS}}
VECTORS = ROOT / "schemas" / "vectors"  # the golden vectors every implementation is checked against
GOLDEN = {name: json.loads((VECTORS / f"{name}.json").read_text()) for name in set(MESSAGE_OF.values())}
SEQ0 = 10**12  # the fuzzer's seqs, far from the supervisor's (1, 2, 3, ...)
CHEAP_PER_EXAMPLE = 3  # seeded byte-level mutations sent with each hypothesis example


# --- the oracle: each receiver's own decoder and checks -------------------------------------------------------


class Oracle:
    """Predicts whether the readers of a key reject a payload: "reject", "accept" or "unsure" (a verdict that
    depends on the receiver's timing or state: a stamp near the skew limit, a speed bound near the limit).

    ``states`` are the plant's states of the last second: an axis bounds a command's speed from its own state,
    newer than any of these, and the arm may have slowed down or sped up since."""

    def __init__(self) -> None:
        sink = self._sink = Boundary("oracle")
        self.states: list[LooseState] = []
        self._hot = {"plant_state": HotDecoder(sink, T.PlantState), "axis_effort": HotDecoder(sink, T.AxisEffort)}
        self._plain = {"deadline_report": Decoder(T.DeadlineReport), "error_report": Decoder(T.ErrorReport)}
        self._typed = {"impedance_command": Decoder(T.ImpedanceCommand), "task_command": Decoder(T.TaskCommand),
                       "invaders": Decoder(T.Invaders)}

    def verdict(self, key: str, payload: bytes, encoding: str) -> str:
        name = MESSAGE_OF[key]
        if name in self._hot:
            return "accept" if self._hot[name].decode(key, payload, encoding) is not None else "reject"
        decoder = self._plain.get(name) or self._typed[name]
        msg = self._sink.decode(decoder, key, payload, encoding)  # types, version; any exception is a rejection
        if msg is None:
            return "reject"
        if name in self._plain:
            return "accept"
        now = time.time()
        near = abs(abs(msg.stamp_s - now) - ENV.max_clock_skew_s) < 1.0  # type: ignore[attr-defined]
        try:
            if name == "impedance_command":
                check_impedance(msg, ENV, now, ARM)  # type: ignore[arg-type]
            elif name == "task_command":
                check_task(msg, ENV, now, ARM)  # type: ignore[arg-type]
            else:
                check_invaders(msg, ENV, now)  # type: ignore[arg-type]
        except Exception:
            return "unsure" if near else "reject"  # a rejection that a stamp near the limit may have decided
        if near:
            return "unsure"
        if name == "impedance_command":  # the axes drop a command that comes past its time to live
            late = now - msg.stamp_s - msg.ttl_s - STALE_AFTER_TTL_S  # type: ignore[attr-defined]
            if abs(late) < 0.5:
                return "unsure"
            if late > 0:
                return "reject"
        return self._speed(msg) if name == "impedance_command" else "accept"  # type: ignore[arg-type]

    def _speed(self, cmd: T.ImpedanceCommand) -> str:
        if not self.states:
            return "unsure"
        pf = core_scalar.PointField.of(to_field(cmd))
        limit = speed_limit(cmd, ENV)
        moving = max(speed_bound(pf, s.q, s.qd, ARM, M_MIN) for s in self.states)
        if moving < 0.5 * limit:
            return "accept"
        # The arm's kinetic energy comes and goes within a fraction of a second (CI once had a command refused
        # from a fast state that the axis, from its newer, slower one, rightly accepted): a rejection the oracle
        # is sure of comes from the field's potential alone, with the arm at rest, wherever it was of late. And
        # an axis takes a command over its own limit that lowers the bound in force (a stop is never refused;
        # CI: speed_limit_mps 0 acknowledged): sure only where no bound in force can reach, twice the envelope's
        # top speed (what is in force was accepted within it, and the arm's energy only falls).
        still = min(speed_bound(pf, s.q, (0.0, 0.0, 0.0), ARM, M_MIN) for s in self.states)
        try:
            check_speed_bound(cmd, still / 2.0, ENV)
        except Rejected:
            return "reject" if still > 2.0 * ENV.max_speed_mps else "unsure"
        return "unsure"


# --- what the fuzzer sends ------------------------------------------------------------------------------------

NAN, INF = float("nan"), float("inf")


def _hill(**over: object) -> dict:
    return {"kind": "hill", "centre": [0.3, 0.4, 0.9], "height": 2.0, "range": 0.1, **over}


# field-level damage: (field, value); None deletes the field
IMPEDANCE_DAMAGE: list[tuple[str, object]] = [
    ("x0", [NAN, 0.0, 0.7]), ("x0", [0.5, INF, 0.7]), ("x0", [0.5, 0.1]), ("x0", "here"), ("x0", [1e6, 0.0, 0.0]),
    ("seq", -1), ("seq", 2**63), ("seq", "x"), ("version", 2), ("version", 0), ("ttl_s", 0.0), ("ttl_s", 100.0),
    ("ttl_s", -1.0), ("ttl_s", None), ("stamp_s", "now"), ("stamp_s", NAN), ("stamp_s", -60.0), ("stamp_s", 60.0),
    ("stamp_s", 1e6), ("stiffness", [[100.0, 9.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 100.0]]),
    ("stiffness", [[-100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 100.0]]),
    ("stiffness", [[1e6, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), ("stiffness", [[1.0, 2.0], [3.0, 4.0]]),
    ("damping", [[-5.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 5.0]]),
    ("damping", [[1e4, 0.0, 0.0], [0.0, 1e4, 0.0], [0.0, 0.0, 1e4]]), ("v0", [10.0, 0.0, 0.0]),
    ("fields", [_hill()] * 1100), ("fields", [_hill()] * 100), ("fields", [_hill(range=0.0)]),
    ("fields", [_hill(range=1e-9)]), ("fields", [_hill(height=1e4)]), ("fields", [_hill(range=NAN)]),
    ("fields", [{"kind": "valley", "centre": [0.2, 0.0, 2.5], "k": 300.0, "fmax": 15.0}]),
    ("fields", [{"kind": "valley", "centre": [0.5, 0.0, 0.7], "k": 300.0, "fmax": 1000.0}]),
    ("fields", [{"kind": "vortex", "centre": [0.0, 0.0, 0.0]}]),
    ("fields", [{"kind": "wall", "normal": [0.0, 0.0, 0.0], "offset": 0.0, "k": 100.0}]),
    ("fields", [{"kind": "uniform", "force": [250.0, 0.0, 0.0]}]),  # the energy bound allows ~8 m/s
    ("fields", [{"kind": "uniform", "force": [1000.0, 0.0, 0.0]}]), ("fields", "none"),
    ("effort_limit", [0.0, 0.0, 0.0]), ("effort_limit", [1000.0, 1000.0, 1000.0]), ("speed_limit_mps", 10.0),
    ("speed_limit_mps", 0.0), ("label", "x" * 100),
    # harmless: still valid
    ("unknown_field", 1), ("ttl_s", 1e-3), ("v0", [0.01, 0.0, 0.0]), ("label", "fuzz"),
]
TASK_DAMAGE: list[tuple[str, object]] = [
    ("kind", "dance"), ("kind", "hold"), ("target", [3.0, 0.0, 0.5]), ("target", [NAN, 0.0, 0.7]),
    ("target", [0.5, 0.1]), ("stamp_s", -60.0), ("stamp_s", 60.0), ("version", 3), ("seq", -5),
    ("force_tol_n", -1.0), ("speed_limit_mps", 10.0), ("kind", "manipulate"), ("kind", "transport"),
    ("position_tol_m", 0.0),
]
INVADER_DAMAGE: list[tuple[str, object]] = [
    ("invaders", [{"id": 1, "position": [NAN, 0.0, 0.8], "radius": 0.05}]),
    ("invaders", [{"id": 1, "position": [0.3, 0.4, 0.9], "radius": 0.0}]),
    ("invaders", [{"id": 1, "position": [0.3, 0.4, 0.9], "radius": 20.0}]),
    ("invaders", [{"id": i, "position": [0.3, 0.4, 0.9], "radius": 0.05} for i in range(70)]),
    ("invaders", [{"id": i, "position": [0.3, 0.4, 0.9], "radius": 0.05} for i in range(1100)]),
    ("invaders", [{"id": 1, "position": [20.0, 0.0, 0.0], "radius": 0.05}]),
    ("invaders", [{"id": 1, "position": [0.3, 0.4, 0.9], "velocity": [INF, 0.0, 0.0], "radius": 0.05}]),
    ("invaders", [{"id": 1, "position": [0.3, 0.4, 0.9]}]), ("stamp_s", -60.0), ("stamp_s", 60.0),
    ("version", 2), ("seq", "nine"), ("t_s", INF),
]
STAMPED = ("stamp_s",)


def base_message(key: str, seq: int, now: float) -> dict:
    if key == IMPEDANCE:
        return {"seq": seq, "stamp_s": now, "ttl_s": 0.3, "x0": [0.55, 0.0, 0.7],
                "damping": [[30.0, 0.0, 0.0], [0.0, 30.0, 0.0], [0.0, 0.0, 30.0]],
                "fields": [{"kind": "valley", "centre": [0.55, 0.05, 0.7], "k": 300.0, "fmax": 15.0}]}
    if key == TASK:
        return {"seq": seq, "stamp_s": now, "kind": "reach", "target": [0.55, 0.1, 0.7]}
    return {"seq": seq, "stamp_s": now, "t_s": 0.0,
            "invaders": [{"id": 9, "position": [0.3, 0.45, 0.95], "velocity": [0.0, 0.0, 0.0], "radius": 0.05}]}


def damaged(key: str, seq: int, now: float, picks: list[int]) -> dict:
    catalogue = {IMPEDANCE: IMPEDANCE_DAMAGE, TASK: TASK_DAMAGE, INVADERS: INVADER_DAMAGE}[key]
    d = base_message(key, seq, now)
    for i in picks:
        name, value = catalogue[i % len(catalogue)]
        if value is None:
            d.pop(name, None)
        elif name in STAMPED and isinstance(value, float) and abs(value) < 1e5:
            d[name] = now + value  # relative stamps: stale / in the future
        else:
            d[name] = value
    return d


def golden_bytes(key: str, seq: int, now: float) -> bytes:
    d = dict(GOLDEN[MESSAGE_OF[key]])
    if "seq" in d:
        d["seq"] = seq
    if "stamp_s" in d:
        d["stamp_s"] = now
    return msgpack.packb(d)


def mutate(data: bytes, rng: random.Random) -> bytes:
    """Byte-level damage to a golden vector: bit flips, overwrites, truncation, insertion, deletion, splices."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(7)
        i = rng.randrange(max(1, len(b)))
        if op == 0 and b:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and b:
            b[i] = rng.randrange(256)
        elif op == 2:
            del b[i:]
        elif op == 3:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 4:
            del b[i:i + rng.randint(1, 16)]
        elif op == 5 and b:
            j = rng.randrange(len(b))
            b[i:i] = b[j:j + rng.randint(1, 32)]
        else:
            other = golden_bytes(rng.choice(list(READERS)), 0, 0.0)
            b = b[:i] + bytearray(other[rng.randrange(len(other)):])
    return bytes(b)


leaf = (st.none() | st.booleans() | st.integers(min_value=-(2**63), max_value=2**64 - 1) | st.floats()
        | st.text(max_size=20) | st.binary(max_size=20))
structured = st.recursive(leaf, lambda c: st.lists(c, max_size=6) | st.dictionaries(
    st.sampled_from(["seq", "stamp_s", "x0", "q", "kind", "fields", "version", "axis", "tau", "invaders"])
    | st.text(max_size=8), c, max_size=6), max_leaves=30)


@dataclass
class Shot:
    key: str
    payload: bytes
    encoding: str = MSGPACK


def shots(n_open_seq: list[int]) -> st.SearchStrategy[Shot]:
    """One message for one key; seqs come from a shared counter so that each fuzz command is traceable."""

    def next_seq() -> int:
        n_open_seq[0] += 1
        return SEQ0 + n_open_seq[0]

    keys_ = st.sampled_from([IMPEDANCE] * 4 + [TASK] * 2 + [INVADERS] * 2 + [STATE, OBSERVE, DEADLINE, ERROR]
                            + list(EFFORTS))

    @st.composite
    def one(draw: st.DrawFn) -> Shot:
        key = draw(keys_)
        now = time.time()
        kind = draw(st.sampled_from(["semantic", "semantic", "golden", "random", "structured", "huge"]
                                    if key in OPEN_KEYS else ["golden", "golden", "random", "structured", "huge"]))
        json_ = draw(st.integers(0, 9)) == 0
        if kind == "semantic":
            d = damaged(key, next_seq(), now, draw(st.lists(st.integers(0, 10**6), max_size=2)))
            if json_:
                return Shot(key, json.dumps(d).encode(), JSON)
            return Shot(key, msgpack.packb(d))
        if kind == "golden":
            rng = random.Random(draw(st.integers(0, 2**32)))
            return Shot(key, mutate(golden_bytes(key, next_seq(), now), rng),
                        draw(st.sampled_from([MSGPACK] * 8 + [JSON, "text/plain"])))
        if kind == "random":
            return Shot(key, draw(st.binary(max_size=600)), draw(st.sampled_from([MSGPACK, MSGPACK, JSON])))
        if kind == "structured":
            value = draw(structured)
            if json_:
                return Shot(key, json.dumps(value, default=repr).encode(), JSON)
            return Shot(key, msgpack.packb(value, use_bin_type=True))
        size = draw(st.sampled_from([10_000, 100_000, 300_000]))  # huge arrays and payloads
        return Shot(key, msgpack.packb({"seq": next_seq(), "stamp_s": now, "q": [0.0] * (size // 9),
                                        "fields": [0] * 10}))

    return one()


def cheap_shots(rng: random.Random, n_open_seq: list[int], n: int) -> list[Shot]:
    """More shots per hypothesis example, from a seeded generator: mutated golden vectors and random bytes on
    random keys (cheap to make, so the run drives thousands of messages in seconds)."""
    out = []
    for _ in range(n):
        key = rng.choice(list(READERS))
        n_open_seq[0] += 1
        if rng.random() < 0.75:
            payload = mutate(golden_bytes(key, SEQ0 + n_open_seq[0], time.time()), rng)
        else:
            payload = rng.randbytes(rng.randint(0, 300))
        out.append(Shot(key, payload))
    return out


# --- the run --------------------------------------------------------------------------------------------------


@dataclass
class Sent:
    by_key: dict[str, Counter[str]] = field(default_factory=dict)  # key -> verdict -> count
    skipped_valid: int = 0
    big: Counter[str] = field(default_factory=Counter)  # key -> messages over 64 KiB (zenoh fragments them)
    seq_verdict: dict[int, str] = field(default_factory=dict)  # impedance seqs we sent -> verdict
    seq_shots: dict[int, list[tuple[str, str, bytes]]] = field(default_factory=dict)  # (verdict, encoding, payload)

    def add(self, key: str, verdict: str) -> None:
        self.by_key.setdefault(key, Counter())[verdict] += 1


class _Seq(msgspec.Struct):
    seq: int  # other fields are skipped, as the receivers' typed decoders skip unknown ones


_PEEK, _PEEK_JSON = msgspec.msgpack.Decoder(_Seq), msgspec.json.Decoder(_Seq)


def peek_seq(payload: bytes, encoding: str) -> int | None:
    """The seq a receiver would read, or None."""
    try:
        return (_PEEK_JSON if encoding == JSON else _PEEK).decode(payload).seq
    except Exception:
        return None


def recent(rec: Recording, window_s: float) -> list[LooseState]:
    """The states that came in the last ``window_s`` seconds (read from the end: the recording grows long)."""
    with rec.lock:
        t_end = time.monotonic() - window_s
        out = list(itertools.takewhile(lambda item: item[0] >= t_end, reversed(rec.items)))
    return [m for _, _, m in out]


def fuzz_running_system(tmp_path, n_messages: int) -> None:  # type: ignore[no-untyped-def]
    up = MarbleUp(tmp_path, "--clock", "lockstep", "--scenario", "invaders", "--duration", "600")
    try:
        up.wait_ready()
        with tap(up.endpoint) as t:
            errors = t.record(ERROR, T.ErrorReport)
            observed = t.record(OBSERVE, LooseState)
            supervisor_cmds = t.record(IMPEDANCE, T.ImpedanceCommand)
            health = {a: t.record(keys.health(ROBOT, a), T.Health) for a in SERVICES}
            assert eventually(lambda: len(observed.items) > 20, 60.0), "the loop runs before the fuzzing starts"
            # direct links to every service (peers only talk peer to peer): what is sent before is lost
            assert eventually(lambda: len(t.bus.peers()) >= len(SERVICES), 20.0), t.bus.peers()
            # the fuzzer's own publications block rather than drop (the services' drop: that is their design)
            pubs = {k: t.bus.session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                    for k in READERS}
            oracle = Oracle()
            sent = Sent()
            counter = [0]

            def send(shot: Shot) -> None:
                verdict = oracle.verdict(shot.key, shot.payload, shot.encoding)
                if verdict != "reject" and shot.key not in OPEN_KEYS:
                    sent.skipped_valid += 1  # a valid state/effort/... from outside is a spoof: not our business
                    return
                sent.add(shot.key, verdict)
                if len(shot.payload) > 65536:
                    sent.big[shot.key] += 1
                if shot.key == IMPEDANCE and (seq := peek_seq(shot.payload, shot.encoding)) is not None:
                    old = sent.seq_verdict.get(seq)  # a seq sent twice with different verdicts is unsure
                    sent.seq_verdict[seq] = verdict if old in (None, verdict) else "unsure"
                    sent.seq_shots.setdefault(seq, []).append((verdict, shot.encoding, shot.payload[:2000]))
                pubs[shot.key].put(shot.payload, encoding=zenoh.Encoding(shot.encoding), attachment=MARK)
                if len(shot.payload) > 65536:  # zenoh fragments it: let the link drain (it drops, never waits)
                    time.sleep(0.05)

            @settings(max_examples=n_messages // (1 + CHEAP_PER_EXAMPLE), deadline=None, database=None,
                      derandomize=True, phases=[Phase.generate], suppress_health_check=list(HealthCheck))
            @given(shot=shots(counter), seed=st.integers(0, 2**32))
            def drive(shot: Shot, seed: int) -> None:
                oracle.states = recent(observed, 1.0)
                for s in (shot, *cheap_shots(random.Random(seed), counter, CHEAP_PER_EXAMPLE)):
                    send(s)
                    time.sleep(0.0005)  # leave the services (and our own bus threads) some CPU

            t_start = time.monotonic()
            drive()
            fuzz_s = time.monotonic() - t_start
            total = sum(sum(c.values()) for c in sent.by_key.values())
            expected_reports = sum(sent.by_key[k]["reject"] * len(READERS[k]) for k in sent.by_key)
            eventually(lambda: len(errors.items) >= expected_reports, 20.0, 0.1)  # then see who is short
            time.sleep(1.0)  # stragglers
            r, out = up.stop()
            time.sleep(0.5)  # every recording complete: nothing is published any more
            reports = [m for _, _, m in errors.items]
            states = observed.timed()
            acked = {h.cmd_seq for a in AXES for h in health[a].since(t_start)} - {-1}
            applied = {s.cmd_seq for _, s in states} - {-1}  # the command in force in the efforts of each period
            own = set(range(1, 1 + max(c.seq for _, c in supervisor_cmds.timed())))  # the supervisor's: 1, 2, ...
            flaps = [(round(w - t_start, 2), n, a) for w, n, a in t.alive_changes if w > t_start]
    finally:
        up.close()
    print(f"fuzz: {total} messages in {fuzz_s:.1f} s ({sent.skipped_valid} valid ones on loop keys not sent); "
          f"verdicts per key: { {k.split('/', 2)[-1]: dict(v) for k, v in sent.by_key.items()} }; "
          f"{len(reports)} error reports; liveliness changes during the run: {flaps}")

    # zero crashes
    assert r["restarts"] == 0 and r["restarts_by_service"] == {}, f"no service died:\n{out[-3000:]}"
    logs = "\n".join(p.read_text(errors="replace") for p in (tmp_path / "logs").glob("*.log"))
    assert not re.search(r"Traceback|callback failed", logs), "no exception in any service: " + \
        logs[max(0, logs.find("Traceback") - 200):][:3000]
    # zero invalid commands applied
    valid = {s for s, v in sent.seq_verdict.items() if v == "accept"} | own
    maybe = {s for s, v in sent.seq_verdict.items() if v == "unsure"}
    bad = {s for s, v in sent.seq_verdict.items() if v == "reject"} - valid - maybe
    wrongly = sorted((acked | applied) & bad)[:5]
    assert not wrongly, f"refused commands never acknowledged or applied: acknowledged {sorted(acked & bad)[:5]}, " \
                        f"applied {sorted(applied & bad)[:5]}: {[(q, sent.seq_shots.get(q)) for q in wrongly]}"
    odd = (applied | acked) - valid - maybe
    assert not odd, f"only commands that were sent, and valid: {[(q, sent.seq_shots.get(q)) for q in odd]}"
    assert any(s >= SEQ0 for s in applied), "valid fuzz commands were applied too (the test can tell)"
    # finite state throughout
    assert len(states) > 100, "the loop kept running"
    for _, s in states:
        assert all(math.isfinite(v) for v in (s.t_s, *s.q, *s.qd, *s.x, *s.v)), f"non-finite state {s}"
    seqs = [s.seq for _, s in states]
    assert all(b > a for a, b in itertools.pairwise(seqs)), "one plant, never restarted, its states in order"
    # the error counts match what was sent. Reports travel like everything else (a publisher drops rather than
    # waits); each carries its service's running count, so the total is exact even if a report was lost.
    seen = Counter((m.service, m.key) for m in reports)
    total = {svc: max([m.count for m in reports if m.service == svc]
                      + [h.rejected for h in health[svc].since(t_start)], default=0) for svc in SERVICES}
    lost = {svc: total[svc] - sum(n for (sv, _), n in seen.items() if sv == svc) for svc in SERVICES}
    wrong = {}
    for svc in SERVICES:
        mine = [k for k in sent.by_key if svc in READERS[k]]
        lo = sum(sent.by_key[k]["reject"] for k in mine)
        hi = lo + sum(sent.by_key[k]["unsure"] for k in mine)
        if not lo <= total[svc] <= hi:
            wrong[svc] = f"rejected {total[svc]} in all, sent {lo}..{hi} bad ones to it"
        for k in mine:
            v = sent.by_key[k]
            if not v["reject"] - lost[svc] <= seen[(svc, k)] <= v["reject"] + v["unsure"]:
                wrong[(svc, k)] = f"reported {seen[(svc, k)]} ({lost[svc]} reports lost), sent {dict(v)}"
    assert not wrong, f"each reader rejects each bad message once: {wrong}; the supervisor's own per key: " \
                      f"{ {k: n for k, n in r['rejected_by_key'].items()} }; liveliness changes: {flaps}"
    assert sum(lost.values()) <= 0.02 * len(reports), f"few reports lost on the way: {lost}"
    unexpected = {sk: n for sk, n in seen.items() if sk[1] not in READERS or sk[0] not in READERS[sk[1]]}
    assert not unexpected, f"no other rejections: {unexpected}"
    for m in reports:
        assert m.reason and len(m.reason) > 10, f"a reason a human can act on: {m}"
    assert r["rejected_by_service"] == {s: n for s, n in total.items() if n}, \
        "marble up's report counts every service's rejections"
    assert r["rejected_messages"] == sum(total.values())


def test_fuzzed_messages_at_every_key_are_reported_and_dropped_while_the_loop_runs_on(tmp_path):
    fuzz_running_system(tmp_path, n_messages=2000)


@pytest.mark.slow
def test_long_fuzz_of_the_running_system(tmp_path):
    fuzz_running_system(tmp_path, n_messages=12000)
