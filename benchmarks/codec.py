"""The hot-path messages encoded and decoded by msgspec (what marble uses) beside msgpack-python (the baseline).

Per message type on the loop's path (PlantState, 1 per period, read by 3 axes; AxisEffort, 3 per period): encode
and typed, validated decode with msgspec (``marble.messages.codec``), against ``msgpack.packb`` of the same message
as a dict and ``msgpack.unpackb`` back to a dict (which validates nothing: the fair baseline would cost more).
The wire bytes are the same either way (checked here).

    .venv/bin/python benchmarks/codec.py [--repeat 20000]
"""

from __future__ import annotations

import argparse
import sys

import msgpack
import msgspec
from machine import best_us

from marble.messages import golden
from marble.messages import types as T
from marble.messages.codec import encode


def time_codecs(msg: msgspec.Struct, repeat: int) -> tuple[float, float, float, float]:
    """(msgspec encode, msgspec typed decode, msgpack-python encode, msgpack-python decode), us per call."""
    wire = encode(msg)
    as_dict = msgspec.to_builtins(msg)
    if msgpack.packb(as_dict) != wire:
        raise SystemExit(f"{type(msg).__name__}: msgpack-python's bytes differ from msgspec's")
    typed = msgspec.msgpack.Decoder(type(msg))
    return (best_us(lambda: encode(msg), repeat), best_us(lambda: typed.decode(wire), repeat),
            best_us(lambda: msgpack.packb(as_dict), repeat), best_us(lambda: msgpack.unpackb(wire), repeat))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=20000, help="calls per timing round (default: %(default)s)")
    args = p.parse_args(argv)
    vectors = golden.golden_vectors()
    print(f"{'message':<14} {'bytes':>5}  {'msgspec enc':>11} {'dec':>6} {'sum':>6}   "
          f"{'msgpack-python enc':>18} {'dec':>6} {'sum':>6}   ratio")
    for name, kind in (("plant_state", T.PlantState), ("axis_effort", T.AxisEffort)):
        msg = vectors[name]
        assert isinstance(msg, kind)
        e1, d1, e2, d2 = time_codecs(msg, args.repeat)
        print(f"{name:<14} {len(encode(msg)):>5}  {e1:>11.2f} {d1:>6.2f} {e1 + d1:>6.2f}   "
              f"{e2:>18.2f} {d2:>6.2f} {e2 + d2:>6.2f}   {(e2 + d2) / (e1 + d1):.1f}x")
    print("(us per call, best of 5 rounds; msgpack-python builds dicts and checks nothing)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
