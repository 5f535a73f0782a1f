"""What a fresh impedance command costs the axes of one robot: G axes in one process, beside G processes of one.

The supervisor re-commands ~50 times a second, each command with a new seq. Every axis then decodes and validates
it, works out its energy bound from its last state and how far it would step the efforts (the fade's choice), and
acknowledges it: all while its state callback waits for the GIL. A process of several axes (``--axes-per-worker
G``) decodes and validates once and shares those figures between its axes (``AxisWorker.accept``'s memo). This
times, warm, on the in-memory bus, per command (a state between commands, as in the loop; the states' own cost is
measured alone and taken off):

- one axis process (the baseline's unit), and G of them one after another (what G processes do, in all);
- one process of G axes.

A reach command near the hand with one invader's hill on the links, for the paper's arm (G = 3) and the Panda
(G = 4, as ``--axes-per-worker 4`` groups its first four axes).

    .venv/bin/python benchmarks/group_command.py [--repeat 300]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import msgspec
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # allow `python benchmarks/group_command.py` from a checkout
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from machine import micro_args  # noqa: E402

from marble.messages import keys  # noqa: E402
from marble.messages import types as T  # noqa: E402
from marble.messages.codec import encode  # noqa: E402
from marble.robot.arm import arm_model  # noqa: E402
from marble.runtime.bus import Sample  # noqa: E402
from marble.runtime.memory import MemoryNetwork  # noqa: E402
from marble.services.axis import AxisConfig, AxisGroup  # noqa: E402
from marble.services.plant.model import DEFAULT_Q0  # noqa: E402
from marble.services.supervisor.policy import PolicyParams, reach_command  # noqa: E402

MSGPACK = "application/msgpack"
ROBOT = keys.DEFAULT_ROBOT


class Scene:
    """A model at its start pose, a stream of fresh reach commands near its hand, and states to answer."""

    def __init__(self, model: str, n_commands: int) -> None:
        self.kin = arm_model(model)
        self.q = DEFAULT_Q0[model]
        self.qd = (0.0,) * self.kin.n
        fx, fy, fz = (float(c) for c in self.kin.fk(self.q))
        self.x = x = (fx, fy, fz)
        invaders = [T.Invader(id=0, position=(x[0], x[1] + 0.15, x[2]), radius=0.05)]
        p = PolicyParams(model=model)
        self.commands = [reach_command(100 + i, time.time(), (x[0] + 0.05, x[1], x[2] + 0.001 * (i % 2)), invaders,
                                       np.array(self.q), np.array(self.qd), p)[0] for i in range(n_commands)]
        self.seq = 0

    def command(self, i: int) -> Sample:  # stamped now: not past its time to live
        cmd = msgspec.structs.replace(self.commands[i % len(self.commands)], stamp_s=time.time())
        return Sample(keys.impedance(ROBOT), encode(cmd), MSGPACK, None)

    def state(self) -> Sample:
        self.seq += 1
        st = T.PlantState(seq=self.seq, t_s=self.seq * 1e-3, stamp_s=time.time(), q=self.q, qd=self.qd, x=self.x,
                          v=(0.0, 0.0, 0.0), tau=(0.0,) * self.kin.n)
        return Sample(keys.state(ROBOT), encode(st), MSGPACK, None)


def per_command_us(model: str, axes: int, in_one: bool, repeat: int) -> float:
    """us per fresh command for ``axes`` axes: in one process (``in_one``) or one process each."""
    scene = Scene(model, repeat)
    groups = [AxisGroup(AxisConfig(axis=0, group=axes, model=model), MemoryNetwork().bus())] if in_one else [
        AxisGroup(AxisConfig(axis=i, model=model), MemoryNetwork().bus()) for i in range(axes)]

    def run(n: int, commands: bool) -> float:
        t0 = time.perf_counter()
        for i in range(n):
            if commands:
                c = scene.command(i)
                for g in groups:
                    g.on_command(c)
            s = scene.state()
            for g in groups:
                g.on_state(s)
        return time.perf_counter() - t0

    run(20, True)  # warm, and a command in force (the next ones fade in over it or come in at once)
    best = float("inf")
    for _ in range(3):
        both, states = run(repeat, True), run(repeat, False)
        best = min(best, (both - states) / repeat * 1e6)
    for g in groups:
        g.close()
    return best


def main(argv: list[str] | None = None) -> int:
    args = micro_args(__doc__ or "", argv, 300, "commands")
    print(f"{'model':<6} {'G':>2} {'one axis':>9} {'G processes':>12} {'one process of G':>17}   "
          "(us per fresh command, warm; best of 3 rounds)")
    for model, g in (("rrp", 3), ("panda", 4)):
        one = per_command_us(model, 1, False, args.repeat)
        apart = per_command_us(model, g, False, args.repeat)
        together = per_command_us(model, g, True, args.repeat)
        print(f"{model:<6} {g:>2} {one:>9.0f} {apart:>12.0f} {together:>17.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
