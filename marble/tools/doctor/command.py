"""``marble doctor``: measure this machine's floors at a few rates and say which rate it holds."""

from __future__ import annotations

import argparse
import json

from marble.tools.args import positive
from marble.tools.doctor.verdict import MAX_SHAPE_MISS, MAX_SHAPE_P99_SHARE, Floor, best_rate

DEFAULT_RATES = (250.0, 500.0, 1000.0, 2000.0)


def diagnose(rates: tuple[float, ...], seconds: float, progress: bool = False) -> list[Floor]:
    """The floors at each rate (see :mod:`marble.tools.doctor`): the cyclic floor at every rate, then the shape."""
    from marble.tools.doctor.probe import measure

    if progress:
        print(f"doctor: the cyclic floor and the loop's shape at {', '.join(f'{r:g}' for r in rates)} Hz, "
              f"{seconds:g} s each ...", flush=True)
    cyclic = measure("cyclic", list(rates), seconds)
    shape = measure("shape", list(rates), seconds)
    return [Floor(rate_hz=r, cyclic_miss=c["miss_rate"], shape_miss=s["miss_rate"], shape_p50_us=s["rtt_p50_us"],
                  shape_p99_us=s["rtt_p99_us"]) for r, c, s in zip(rates, cyclic, shape, strict=True)]


def cmd_doctor(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    rates = tuple(sorted(set(args.rates)))
    floors = diagnose(rates, args.seconds, progress=not args.json)
    best = best_rate(floors)
    if args.json:
        print(json.dumps({"floors": [{"rate_hz": f.rate_hz, "cyclic_miss": f.cyclic_miss,
                                      "shape_miss": f.shape_miss, "shape_p50_us": f.shape_p50_us,
                                      "shape_p99_us": f.shape_p99_us, "holds": f.holds}
                                     for f in floors],
                          "best_rate_hz": best.rate_hz if best else None}))
        return 0 if best else 1
    print(f"\n{'rate':>7}  {'cyclic floor':>12}  {'loop shape':>10}  {'RTT p50':>8}  {'p99':>6}  {'period':>6}  holds")
    for f in floors:
        print(f"{f.rate_hz:>5g} Hz  {100 * f.cyclic_miss:>10.3f} %  {100 * f.shape_miss:>8.3f} %  "
              f"{f.shape_p50_us:>6.0f} us  {f.shape_p99_us:>6.0f}  {f.period_us:>6.0f}  "
              f"{'yes' if f.holds else 'no'}")
    print(f"\ncyclic floor: ticks a do-nothing real-time thread woke more than a period late; loop shape: paced round "
          f"trips of 1 ping and 3 pongs over marble's bus longer than a period. A rate holds when both miss "
          f"<= {100 * MAX_SHAPE_MISS:g} % and its p99 leaves {100 * (1 - MAX_SHAPE_P99_SHARE):.0f} % of the period "
          "for the loop's work.")
    if best is None:
        print(f"this machine holds none of {', '.join(f'{r:g}' for r in rates)} Hz now: try lower rates "
              "(--rates 100,200) or a quieter machine; marble up --clock lockstep runs at any speed")
        return 1
    expect = best.least_miss
    print(f"this machine holds {best.rate_hz:g} Hz now; expect a miss rate of at least {100 * expect:.3f} % there "
          f"(marble up --rate {best.rate_hz:g}, or --rate auto)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    p = sub.add_parser("doctor", help="measure what this machine can hold (real-time floors) and pick a rate",
                       description="Measures, at each rate, the cyclic floor (a real-time thread that only wakes "
                       "each tick) and the loop's bare shape (1 ping, 3 pongs over marble's bus), and says which "
                       "rate this machine holds with which miss rate. About 2 x --seconds per rate.")
    p.add_argument("--rates", type=lambda s: [positive(x) for x in s.split(",")], default=list(DEFAULT_RATES),
                   metavar="HZ,HZ", help="candidate rates (default: %(default)s)")
    p.add_argument("--seconds", type=positive, default=2.0, help="seconds per measurement (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print JSON (exit 1 when no rate holds)")
    p.set_defaults(handler=cmd_doctor)
