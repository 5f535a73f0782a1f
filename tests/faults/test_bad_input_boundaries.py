"""Bad input at every subscriber: counted, reported on the error key with a reason, dropped; the last good value
stays, and nothing that reaches the plant is NaN. In-process (memory bus), so every path is exercised exactly."""

from __future__ import annotations

import math
import threading
import time

import msgpack
import msgspec
from hypothesis import given, settings
from hypothesis import strategies as st

from marble.core import arm
from marble.messages import golden, keys
from marble.messages import types as T
from marble.messages.boundary import Boundary, ErrorTally, HotDecoder
from marble.messages.codec import JSON, MSGPACK, Decoder, encode, encode_json
from marble.runtime.bus import Sample
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.axis import AxisConfig, AxisWorker
from marble.services.plant.deadline import DeadlineMonitor
from marble.services.plant.service import EffortGather
from marble.services.supervisor.monitor import Monitor

GOLDEN = golden.golden_vectors()


class Reports:
    """A boundary's report sink: the decoded ErrorReports."""

    def __init__(self) -> None:
        self.items: list[T.ErrorReport] = []
        self._dec = Decoder(T.ErrorReport)

    def __call__(self, payload: bytes) -> None:
        self.items.append(self._dec.decode(payload))


def as_dict(name: str, **over: object) -> dict:
    d = msgspec.to_builtins(GOLDEN[name])
    d.update(over)
    return d


def test_hot_decoder_accepts_msgpack_and_json_and_reports_the_rest_with_a_reason():
    reports = Reports()
    dec = HotDecoder(Boundary("axis0", reports), T.PlantState)
    good = GOLDEN["plant_state"]
    assert dec.decode("k", encode(good), MSGPACK) == good
    assert dec.decode("k", encode_json(good), JSON) == good, "a valid JSON state is accepted, not reported"
    bad = {
        b"\xc1": "undecodable PlantState",
        msgpack.packb(as_dict("plant_state", q=[0.0, float("nan"), 0.0])): "invalid PlantState",
        msgpack.packb(as_dict("plant_state", version=9)): "unsupported version 9",
        msgpack.packb(as_dict("plant_state", seq=77, qd=[1.0, 2.0])): "invalid PlantState",
        b"\x00" * (300 * 1024): "exceeds",
    }
    for payload, _ in bad.items():
        assert dec.decode("marble/arm1/state", payload, MSGPACK) is None
    assert [r.count for r in reports.items] == [1, 2, 3, 4, 5], "each rejection counted once, in order"
    for report, reason in zip(reports.items, bad.values(), strict=True):
        assert reason in report.reason and report.key == "marble/arm1/state" and report.service == "axis0"
    assert reports.items[3].seq == 77, "the seq of a rejected message is reported when it can be read"


def test_plant_reports_bad_efforts_on_the_error_key_and_never_takes_them():
    reports = Reports()
    gather = EffortGather(DeadlineMonitor(), Boundary("plant", reports))
    gather.expect(5)
    nan = msgpack.packb({"axis": 1, "seq": 5, "tau": float("nan")})
    wrong_axis = msgpack.packb({"axis": 7, "seq": 5, "tau": 1.0})
    for payload in (nan, wrong_axis, b"garbage"):
        gather(Sample("marble/arm1/effort/1", payload))
    assert gather.take()[0] == [None, None, None], "no bad effort is ever applied"
    assert gather.rejected == 3 and [r.key for r in reports.items] == ["marble/arm1/effort/1"] * 3
    assert "tau" in reports.items[0].reason and "axis" in reports.items[1].reason, reports.items
    gather(Sample("marble/arm1/effort/1", encode(T.AxisEffort(axis=1, seq=5, tau=2.5))))
    assert gather.take()[0] == [None, 2.5, None], "a good effort after bad ones is taken"


def test_supervisor_monitor_reports_bad_observe_invaders_and_deadline_samples_and_keeps_the_last_good():
    reports = Reports()
    mon = Monitor(Boundary("supervisor", reports))
    now = time.time()
    st0 = GOLDEN["plant_state"]
    inv0 = msgspec.structs.replace(GOLDEN["invaders"], stamp_s=now)
    dl0 = GOLDEN["deadline_report"]
    mon.on_state(Sample(keys.observe("arm1"), encode(st0)))
    mon.on_invaders(Sample(keys.invaders("arm1"), encode(inv0)))
    mon.on_deadline(Sample(keys.deadline("arm1"), encode(dl0)))
    assert (mon.state, mon.invaders, mon.deadline) == (st0, inv0, dl0)
    mon.on_state(Sample(keys.observe("arm1"), msgpack.packb(as_dict("plant_state", x=[0.0, math.inf, 0.0]))))
    mon.on_invaders(Sample(keys.invaders("arm1"), msgpack.packb(as_dict("invaders", stamp_s=now - 60.0))))
    stale_reason = reports.items[-1].reason
    big = {**as_dict("invaders", stamp_s=now), "invaders": [as_dict("invaders")["invaders"][0]] * 64}
    mon.on_invaders(Sample(keys.invaders("arm1"), msgpack.packb(big)))
    mon.on_deadline(Sample(keys.deadline("arm1"), b"\xff\xfe"))
    assert (mon.state, mon.invaders, mon.deadline) == (st0, inv0, dl0), "the last good values stay"
    assert [r.key.rsplit("/", 1)[-1] for r in reports.items] == ["observe", "invaders", "invaders", "deadline"]
    assert "old" in stale_reason and "64 invaders" in reports.items[2].reason, reports.items


def test_error_tally_counts_every_service_s_rejections_even_when_reports_are_lost_or_it_restarts():
    own = Boundary("supervisor")
    tally = ErrorTally(own, "supervisor")

    def report(service: str, count: int, key: str = "marble/arm1/state") -> None:
        r = T.ErrorReport(stamp_s=0.0, service=service, key=key, reason="x", count=count)
        tally.on_sample(keys.error("arm1"), encode(r), MSGPACK)

    for c in (1, 2, 4):  # report 3 was lost on the way
        report("axis0", c)
    for c in (1, 2, 3, 1, 2):  # the plant restarted after its third rejection
        report("plant", c, "marble/arm1/effort/1")
    report("supervisor", 9)  # its own: the owner's boundary has the exact count
    for _ in range(4):
        own.reject("marble/arm1/command/task", "bad task")
    tally.on_sample(keys.error("arm1"), b"not an error report", MSGPACK)  # rejected by the owner's boundary
    by_service, by_key = tally.totals()
    assert by_service == {"axis0": 4, "plant": 5, "supervisor": 5}, by_service
    assert by_key == {"marble/arm1/state": 3, "marble/arm1/effort/1": 5, "marble/arm1/command/task": 4,
                      "marble/arm1/error": 1}, "per key: the reports received"
    reasons = tally.last_reasons()  # the run report's rejected_last_reason: why, not only how many
    assert reasons["axis0"] == "x" and reasons["plant"] == "x", reasons
    assert reasons["supervisor"].startswith("invalid ErrorReport"), "its own last: the undecodable report"


def test_boundary_counts_exactly_under_concurrent_rejections():
    reports = Reports()
    lock = threading.Lock()

    def sink(payload: bytes) -> None:
        with lock:
            reports(payload)

    b = Boundary("axis0", sink)
    dec = Decoder(T.ImpedanceCommand)

    def hammer(key: str) -> None:
        for _ in range(500):
            b.decode(dec, key, b"\xc1", MSGPACK)

    threads = [threading.Thread(target=hammer, args=(f"k{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert b.rejected == 2000 and sum(b.rejected_by_key.values()) == 2000
    assert sorted(r.count for r in reports.items) == list(range(1, 2001)), "every report has its own count"


finite = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False)
vec = st.tuples(finite, finite, finite)


class _AxisRig:
    """One axis worker on the memory bus, shared by the examples (building one computes the arm's m_min)."""

    def __init__(self) -> None:
        net = MemoryNetwork()
        self.shell = ServiceShell(CommonConfig(), "axis1", net.bus())
        self.worker = AxisWorker(AxisConfig(axis=1), self.shell)
        peer = net.bus()
        self.out: list[T.AxisEffort] = []
        dec = Decoder(T.AxisEffort)  # the plant's types: a NaN effort would not even decode
        peer.subscribe(keys.effort("arm1", 1), lambda s: self.out.append(dec.decode(s.payload)))
        self.cmd = peer.publisher(keys.impedance("arm1"))
        self.state = peer.publisher(keys.state("arm1"))


_rig: list[_AxisRig] = []


@settings(max_examples=300, deadline=None)
@given(q=vec, qd=vec, t_s=finite)
def test_axis_answers_any_valid_state_with_a_finite_effort_within_the_limit(q, qd, t_s):
    if not _rig:
        _rig.append(_AxisRig())
    rig = _rig[0]
    rig.out.clear()
    rig.cmd.put(encode(T.ImpedanceCommand(seq=1, stamp_s=time.time(), ttl_s=1.0, x0=(0.6, 0.0, 0.7),
                                          stiffness=((300.0, 0, 0), (0, 300.0, 0), (0, 0, 300.0)),
                                          damping=((30.0, 0, 0), (0, 30.0, 0), (0, 0, 30.0)))))
    for k in range(2):
        rig.state.put(encode(T.PlantState(seq=k, t_s=t_s, stamp_s=0.0, q=q, qd=qd, x=(0.6, 0.0, 0.7),
                                          v=(0.0, 0.0, 0.0))))
    assert len(rig.out) == 2, "every valid state is answered"
    for e in rig.out:
        assert math.isfinite(e.tau) and abs(e.tau) <= arm.ArmParams().effort_limit[1], e
