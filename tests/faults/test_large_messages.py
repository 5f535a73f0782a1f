"""Every refused message is reported, whatever its size: a client's command through the router reaches every
axis worker, which reports it on the error key with its reason; the command in force stays."""

from __future__ import annotations

import time

import msgpack
import pytest
from faultkit import MarbleUp, eventually, tap

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import MAX_PAYLOAD_BYTES
from marble.runtime import BusConfig, open_bus

pytestmark = pytest.mark.integration

ROBOT = "arm1"
DAMPING = [[20.0, 0.0, 0.0], [0.0, 20.0, 0.0], [0.0, 0.0, 20.0]]


def oversized_x0(n_floats: int, seq: int) -> bytes:
    """An impedance command whose x0 holds ``n_floats`` floats (9 bytes each in msgpack) instead of 3."""
    return msgpack.packb({"version": T.VERSION, "seq": seq, "stamp_s": time.time(), "ttl_s": 0.2,
                          "x0": [0.5] * n_floats, "damping": DAMPING})


@pytest.mark.timeout(240)
def test_a_client_command_of_10_kb_to_300_kb_through_the_router_is_reported_by_every_axis(tmp_path):
    up = MarbleUp(tmp_path, "--clock", "lockstep", "--duration", "3600", "--robot", ROBOT, "--scenario", "free")
    try:
        up.wait_ready()
        with tap(up.endpoint, ROBOT) as t:
            errors = t.record(keys.error(ROBOT), T.ErrorReport)
            health = t.record(keys.health(ROBOT, "*"), T.Health)
            # a client of the router, as an outside program would be (zenoh-python + msgpack, not marble's code)
            client = open_bus(BusConfig(mode="client", connect=(up.endpoint,)))
            try:
                assert eventually(lambda: {h.service for h in health.messages()} >= {"axis0", "axis1", "axis2"},
                                  60.0), "every axis worker is up"
                cmd_seq_before = {h.service: h.cmd_seq for h in health.messages() if h.service.startswith("axis")}
                pub = client.publisher(keys.impedance(ROBOT))
                for i, kb in enumerate((10, 100, 250, 300)):
                    payload = oversized_x0(kb * 1000 // 9, seq=900_000 + i)
                    assert abs(len(payload) - kb * 1000) < 200, len(payload)
                    t0 = time.monotonic()
                    pub.put(payload)

                    def reported(seq: int = 900_000 + i, oversize: bool = len(payload) > MAX_PAYLOAD_BYTES,
                                 since: float = t0) -> set[str]:
                        mine = [e for e in errors.since(since) if e.key == keys.impedance(ROBOT)
                                and (e.seq == seq or (oversize and "exceeds" in e.reason))]
                        return {e.service for e in mine}

                    assert eventually(lambda r=reported: r() >= {"axis0", "axis1", "axis2"}, 15.0), \
                        f"a {len(payload)} B command is reported by every axis (got {reported()})"
                    reasons = {e.reason for e in errors.since(t0) if e.service == "axis0"}
                    if len(payload) > MAX_PAYLOAD_BYTES:
                        assert any("exceeds 262144 B" in r for r in reasons), reasons
                    else:
                        assert any("Expected `array` of length 3" in r and "$.x0" in r for r in reasons), reasons
                time.sleep(0.5)
                after = {h.service: h.cmd_seq for h in health.since(time.monotonic() - 0.5)
                         if h.service.startswith("axis")}
                for axis, seq in after.items():
                    assert seq < 900_000, f"{axis}: no refused command was put in force (in force: {seq})"
                assert cmd_seq_before, "the axes reported health before"
            finally:
                client.close()
        up.stop()
    finally:
        up.close()
