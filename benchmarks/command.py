"""What one impedance command costs an axis worker, with the numpy route it replaced beside it, same run.

Every axis validates and compiles each command it receives (the supervisor re-commands ~50 times a second), and
its real-time state callback cannot run while that holds the GIL. For reach commands with 1, 3 and 10 invaders
(hills) this times, warm, per command:

- the whole of it, as the axis takes it up: decode, validate, compile, the energy bound from the last state, the
  acknowledgement (``AxisWorker.take_command`` on the in-memory bus);
- the compile: ``to_point_field`` (plain floats) against ``PointField.of(to_field(cmd))`` (the numpy route);
- the K and B checks: the pivoted LDL^T of ``marble.messages.validate`` against ``numpy.linalg.eigvalsh``.

In the running loop the same work takes ~3x longer (cold caches): see docs/performance.md.

    .venv/bin/python benchmarks/command.py [--repeat 2000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # allow `python benchmarks/command.py` from a checkout
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from machine import best_us  # noqa: E402

from marble.core import scalar  # noqa: E402
from marble.messages import keys, validate  # noqa: E402
from marble.messages import types as T  # noqa: E402
from marble.messages.codec import encode  # noqa: E402
from marble.messages.convert import to_field, to_point_field  # noqa: E402
from marble.runtime.bus import Sample  # noqa: E402
from marble.runtime.memory import MemoryNetwork  # noqa: E402
from marble.runtime.service import CommonConfig, ServiceShell  # noqa: E402
from marble.services.axis import AxisConfig, AxisWorker  # noqa: E402
from marble.services.supervisor.policy import PolicyParams, reach_command  # noqa: E402

Q, QD = (0.2, 0.35, 0.65), (0.0, 0.0, 0.0)
MSGPACK = "application/msgpack"


def eigvalsh_check(m: T.Mat3, limit: float) -> None:
    """The numpy route: symmetric, then the eigenvalues within [0, limit]."""
    a = np.asarray(m, dtype=float)
    scale = max(1.0, float(np.abs(a).max()))
    if np.abs(a - a.T).max() > validate.SYMMETRY_TOL * scale:
        raise validate.Rejected("not symmetric")
    eig = np.linalg.eigvalsh(a)
    if eig[0] < -validate.SYMMETRY_TOL * scale or eig[-1] > limit:
        raise validate.Rejected("eigenvalues")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--repeat", type=int, default=2000, help="calls per timing round (default: %(default)s)")
    args = parser.parse_args()
    shell = ServiceShell(CommonConfig(), "axis1", MemoryNetwork().bus())
    worker = AxisWorker(AxisConfig(axis=1), shell)
    state = T.PlantState(seq=1, t_s=0.0, stamp_s=time.time(), q=Q, qd=QD, x=(0.5, 0.1, 0.8), v=(0, 0, 0),
                         f_contact=(0, 0, 0), f_ext=(0, 0, 0), cmd_seq=-1, tau=(0, 0, 0))
    worker.on_state(Sample(keys.state(shell.robot), encode(state), MSGPACK, None))
    print(f"{'invaders':>8} {'whole command':>14} {'compile: floats':>16} {'numpy':>7} "
          f"{'K, B check: LDL^T':>18} {'eigvalsh':>9}   (us per command, warm)")
    for n in (1, 3, 10):
        inv = [T.Invader(id=i, position=(0.40 + 0.03 * i, 0.1, 0.7), radius=0.04) for i in range(n)]
        cmd, _ = reach_command(100, time.time(), (0.6, 0.0, 0.7), inv, np.array(Q), np.array(QD), PolicyParams())
        sample = Sample(keys.impedance(shell.robot), encode(cmd), MSGPACK, None)
        worker.take_command(sample)
        if worker.active is None or worker.active.seq != cmd.seq:
            raise RuntimeError(f"the axis refused the benchmark's command with {n} invaders")
        whole = best_us(lambda s=sample: worker.take_command(s), args.repeat)  # type: ignore[misc]
        floats = best_us(lambda c=cmd: to_point_field(c), args.repeat)  # type: ignore[misc]
        numpy_route = best_us(lambda c=cmd: scalar.PointField.of(to_field(c)), args.repeat)  # type: ignore[misc]
        ldl = best_us(lambda c=cmd: (validate._check_psd("K", c.stiffness, 5000.0),  # type: ignore[misc]
                                     validate._check_psd("B", c.damping, 500.0)), args.repeat)
        eig = best_us(lambda c=cmd: (eigvalsh_check(c.stiffness, 5000.0),  # type: ignore[misc]
                                     eigvalsh_check(c.damping, 500.0)), args.repeat)
        print(f"{n:>8} {whole:>14.1f} {floats:>16.1f} {numpy_route:>7.1f} {ldl:>18.1f} {eig:>9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
