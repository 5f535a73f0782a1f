"""The perception stub publishes the invaders at its rate of simulated time, however often the observed state comes,
starts again with a restarted plant's clock, and reports every state it cannot read."""

from __future__ import annotations

import threading
import time

from testkit import arm_state

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import Decoder, encode
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.perception import PerceptionConfig, run

ROBOT = keys.DEFAULT_ROBOT
Q, QD = (0.2, 0.35, 0.65), (0.0, 0.0, 0.0)


def test_invaders_go_out_at_the_rate_of_simulated_time_and_again_from_a_restarted_plant_s_clock():
    net = MemoryNetwork()
    shell = ServiceShell(CommonConfig(), "perception", net.bus())
    observer = net.bus()
    sent: list[float] = []
    errors: list[T.ErrorReport] = []
    invaders, reports = Decoder(T.Invaders), Decoder(T.ErrorReport)
    observer.subscribe(keys.invaders(ROBOT), lambda s: sent.append(invaders.decode(s.payload).t_s))
    observer.subscribe(keys.error(ROBOT), lambda s: errors.append(reports.decode(s.payload)))
    observe = observer.publisher(keys.observe(ROBOT))
    stop = threading.Event()
    config = PerceptionConfig(rate_hz=30.0)
    thread = threading.Thread(target=run, args=(config, shell, stop), daemon=True)
    thread.start()

    def wait_for(n: int) -> None:
        deadline = time.monotonic() + 5.0
        while len(sent) < n and time.monotonic() < deadline:
            time.sleep(0.001)
        assert len(sent) >= n, f"publication {n} never came: {sent}"

    try:
        period, expected, last = 1.0 / 30.0, [], None
        times = [k * 0.01 for k in range(101)] + [0.0, 0.01, 0.02, 0.05]  # 1 s at 100 Hz, then a restarted plant
        for k, t in enumerate(times):
            observe.put(encode(arm_state(k, Q, QD, t_s=t)))
            if last is None or t >= last + period or t < last:  # what is due: wait until it is out
                expected.append(t)
                last = t
                wait_for(len(expected))
        observe.put(b"\xc1 not a state")
        deadline = time.monotonic() + 5.0
        while not errors and time.monotonic() < deadline:
            time.sleep(0.001)
    finally:
        stop.set()
        thread.join(5.0)
        shell.close()
    assert sent == expected, f"one publication per 1/30 s of simulated time: {sent}"
    assert 25 <= sum(1 for t in sent[:-2] if t <= 1.0) <= 31, "about 30 a second (the states come every 10 ms)"
    assert sent[-2:] == [0.0, 0.05], "a clock that went back (a restarted plant) starts the rate again"
    assert len(errors) == 1 and errors[0].key == keys.observe(ROBOT), f"the bad state is reported: {errors}"
