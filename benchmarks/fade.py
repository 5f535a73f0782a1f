"""What a new command's fade costs an axis, beside what it replaced, in one run.

For a reach with an invader's hill (the supervisor's ``reach_command``) fading in over another, on the R-R-P arm
and the Panda, per call, warm:

* ``in force alone``: one command's tick (:func:`marble.services.axis.step.step`);
* ``fading``: the mix's tick, its two commands on one pass of the kinematics (today's), beside the two commands
  each on a pass of its own (``two passes``: the tick before);
* ``fade_step``: one period of the filter and its energy gate;
* the choice between fading in and taking it at once: ``effort_change`` (every axis's effort, one pass of the
  whole arm: today's) beside the two steps of the axis's own effort it replaced (``own axis``).

    .venv/bin/python benchmarks/fade.py [--repeat 2000]

Prints the best of 5 rounds per cell, us.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np
from machine import best_us, micro_args

from marble import robot
from marble.messages import types as T
from marble.services.axis import FADE_ALPHA
from marble.services.axis.step import AxisParams, compile_command, effort_change, fade_in, fade_step, step
from marble.services.plant.model import default_q0
from marble.services.supervisor.policy import PolicyParams, reach_command


def main(argv: list[str] | None = None) -> int:
    args = micro_args(__doc__, argv, 2000, "calls")
    print(f"{'model':<6} {'in force alone':>14} {'fading':>7} {'two passes':>11} {'fade_step':>10} "
          f"{'effort_change':>14} {'own axis':>9}   us per call, best of 5 rounds")
    for model in ("rrp", "panda"):
        r = robot.load(model)
        q = (0.2, 0.35, 0.65) if model == "rrp" else tuple(default_q0(r.description))
        qd = (0.05,) * r.n
        params = AxisParams(axis=1, model=model)
        x = r.fk(np.array(q))
        inv = [T.Invader(id=1, position=(float(x[0]) + 0.1, float(x[1]) + 0.2, float(x[2])), radius=0.05)]
        policy = PolicyParams(model=model)
        old, new = (compile_command(reach_command(seq, time.time(), (float(x[0]), float(x[1]) + dy, float(x[2])),
                                                  inv, np.array(q), np.array(qd), policy)[0], 0.0, params)
                    for seq, dy in ((1, 0.1), (2, 0.2)))
        mix = replace(fade_in(new, old), weight=0.3)  # a third of the way in
        top = replace(mix, previous=None, weight=1.0)
        out = step(mix, q, qd, 0.0, params)
        ref = mix.weight * step(top, q, qd, 0.0, params).tau + (1 - mix.weight) * step(old, q, qd, 0.0, params).tau
        if abs(out.tau - ref) > 1e-9 * max(1.0, abs(ref)):
            raise SystemExit(f"{model}: the mix on one pass is not the mix of its two commands")
        alone = best_us(lambda: step(old, q, qd, 0.0, params), args.repeat)  # noqa: B023 - used at once
        fading = best_us(lambda: step(mix, q, qd, 0.0, params), args.repeat)  # noqa: B023
        two = best_us(lambda: (step(top, q, qd, 0.0, params, True),  # noqa: B023
                               step(old, q, qd, 0.0, params, True)), args.repeat)  # noqa: B023
        gate = best_us(lambda: fade_step(mix, FADE_ALPHA, out, q, qd, params.kin, 1e9), args.repeat)  # noqa: B023
        choice = best_us(lambda: effort_change(new, old, q, qd, 0.0, params), args.repeat)  # noqa: B023
        own = best_us(lambda: abs(step(new, q, qd, 0.0, params).tau  # noqa: B023
                                  - step(old, q, qd, 0.0, params).tau), args.repeat)  # noqa: B023
        print(f"{model:<6} {alone:>14.1f} {fading:>7.1f} {two:>11.1f} {gate:>10.1f} {choice:>14.1f} {own:>9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
