"""What an axis says of itself: a command is "in force" only while states come and efforts go out."""

import time

import numpy as np

from marble.messages import keys
from marble.messages import types as T
from marble.messages.codec import encode
from marble.runtime.bus import Sample
from marble.runtime.memory import MemoryNetwork
from marble.runtime.service import CommonConfig, ServiceShell
from marble.services.axis import NO_STATE_S, AxisConfig, AxisWorker
from marble.services.supervisor.policy import PolicyParams, reach_command

Q, QD = (0.2, 0.35, 0.65), (0.0, 0.0, 0.0)
MSGPACK = "application/msgpack"


def _state(seq: int, robot: str) -> Sample:
    st = T.PlantState(seq=seq, t_s=seq * 1e-3, stamp_s=time.time(), q=Q, qd=QD, x=(0.5, 0.1, 0.8), v=(0, 0, 0),
                      f_contact=(0, 0, 0), f_ext=(0, 0, 0), cmd_seq=-1, tau=(0, 0, 0))
    return Sample(keys.state(robot), encode(st), MSGPACK, None)


def _command(seq: int, robot: str) -> Sample:
    cmd, _ = reach_command(seq, time.time(), (0.6, 0.0, 0.7), [], np.array(Q), np.array(QD), PolicyParams())
    return Sample(keys.impedance(robot), encode(cmd), MSGPACK, None)


def test_a_command_is_in_force_while_states_come_and_waits_with_no_state_from_the_plant():
    shell = ServiceShell(CommonConfig(), "axis1", MemoryNetwork().bus())
    worker = AxisWorker(AxisConfig(axis=1), shell)
    robot = shell.robot
    try:
        worker.take_command(_command(7, robot))  # before any state: accepted, to be checked on the first state
        status, detail, _ = worker.status()
        assert status == "ok" and "command 7 accepted, but no state yet from the plant: nothing applied" in detail
        worker.on_state(_state(1, robot))
        status, detail, figures = worker.status()
        assert (status, detail) == ("ok", "command 7 in force") and figures["answered"] == 1.0
        worker._last_state_s -= NO_STATE_S + 0.7  # the plant fell silent (dead, hung, a partition)
        status, detail, _ = worker.status()
        assert status == "ok", "not the axis's fault: its healthcheck stays healthy"
        assert "command 7 accepted, but no state for 1.2 s from the plant: nothing applied" in detail
        worker.on_state(_state(2, robot))
        assert worker.status()[1] == "command 7 in force"
    finally:
        worker.close()
        shell.close()
