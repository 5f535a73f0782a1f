"""A hung service is said within 0.5 s, whatever the lease: every service sends its health every 0.1 s, and the
supervisor says one that has sent none for 0.3 s, and says it again when it speaks. Saying is all it does."""

from __future__ import annotations

import logging
import time

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.bus import Sample
from marble.runtime.service import HEALTH_PERIOD_S
from marble.services.supervisor.monitor import SILENT_S, Monitor

ROBOT = "arm1"


def _health(service: str, status: T.Status = "ok") -> Sample:
    h = T.Health(service=service, stamp_s=time.time(), status=status)
    return Sample(keys.health(ROBOT, service), encode(h), "application/msgpack", None)


def test_a_service_silent_for_longer_than_its_health_period_is_said_once_and_again_when_it_speaks(caplog):
    caplog.set_level(logging.INFO, logger="marble.services.supervisor.monitor")
    m = Monitor()
    m.on_health(_health("axis1"))
    m.on_health(_health("perception"))
    m.say_silences(time.monotonic() + 2 * HEALTH_PERIOD_S)  # two periods without one: nothing said
    assert not caplog.records
    m.spoke["perception"] -= SILENT_S + 0.02  # perception stopped sending; axis1 goes on
    m.on_health(_health("axis1"))
    m.say_silences(time.monotonic())
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and said[0].startswith("perception silent for 0.32 s: no health message"), said
    m.say_silences(time.monotonic() + 0.1)
    assert len(caplog.records) == 1, "said once"
    m.on_health(_health("perception"))
    m.say_silences(time.monotonic())
    assert caplog.records[-1].getMessage().startswith("perception speaks again, after 0.3"), caplog.records[-1]
    assert "perception" not in m.silent


def test_a_service_that_said_it_is_stopping_is_not_awaited_and_the_supervisor_never_awaits_itself(caplog):
    m = Monitor()
    m.on_health(_health("supervisor"))  # its own health (the monitor's boundary is the supervisor's)
    m.on_health(_health("plant"))
    m.on_health(_health("plant", "stopping"))  # the end of its --duration, or Ctrl-C
    m.say_silences(time.monotonic() + 10.0)
    assert not caplog.records and not m.spoke


def test_a_health_message_that_does_not_decode_is_reported_and_counts_for_nothing():
    m = Monitor()
    m.on_health(Sample(keys.health(ROBOT, "axis0"), b"\x93garbage", "application/msgpack", None))
    assert m.boundary.rejected == 1 and not m.spoke


def test_a_supervisor_that_was_stopped_itself_judges_the_others_only_from_when_it_resumed(caplog):
    """SIGSTOPped for 5 s, it said every service silent for 5 s when it resumed: their messages were on the way."""
    m = Monitor()
    m.on_health(_health("plant"))
    m.spoke["plant"] -= 5.0  # the last one it had before its own stop
    now = time.monotonic()
    m.say_silences(now, awake_since=now - 0.05)  # it has been awake again for 0.05 s
    assert not caplog.records
    m.say_silences(now + 0.3, awake_since=now - 0.05)  # and the plant still says nothing: now it is silent
    assert caplog.records and caplog.records[0].getMessage().startswith("plant silent for 0.35 s")
