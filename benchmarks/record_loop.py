"""Recording a real-time run: does `marble record` lose anything, and does it move the loop's miss rate?

Runs `marble up` in real time at RATE, with and without `marble record` on every key, interleaved (A B A B ...,
the order alternating so that a machine drifting in one direction favours neither), and prints for each run the
miss rate and cycle latency beside the other variant's, and for the recorded runs the count per key against
what the plant and the axes say they sent: states = the plant's cycles (its deadline report), efforts per axis =
that axis's answered count (its health figures), both read from the recording itself.

    .venv/bin/python benchmarks/record_loop.py --rate 1000 --duration 60 --repeat 2
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]
MARBLE = str(ROOT / ".venv/bin/marble")


def counts_and_claims(path: Path) -> tuple[dict[str, int], dict[str, float]]:
    """Messages per topic in the file, and the last claims in it: the plant's cycles, each axis's answers."""
    counts: dict[str, int] = {}
    claims: dict[str, float] = {}
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if topic.endswith("/deadline"):
                claims["cycles"] = json.loads(message.data)["cycles"]
            elif topic.endswith("/state") and "first_seq" not in claims:
                claims["first_seq"] = json.loads(message.data)["seq"]  # the recorder joins after the first states
            elif "/health/axis" in topic:
                h = json.loads(message.data)  # the last report before "stopping" (which carries no figures)
                claims[h["service"]] = max(claims.get(h["service"], 0.0), h["figures"].get("answered", 0.0))
    return counts, claims


def run(rate: float, duration: float, port: int, record: bool) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        router = f"tcp/127.0.0.1:{port}"
        up = subprocess.Popen([MARBLE, "up", "--rate", str(rate), "--duration", str(duration), "--quiet",
                               "--no-dashboard", "--report", str(report), "--router", router,
                               "--log-dir", str(Path(tmp) / "logs")], stdout=subprocess.DEVNULL,
                              stderr=subprocess.STDOUT, cwd=ROOT)
        rec = None
        out = Path(tmp) / "run.mcap"
        if record:
            time.sleep(1.0)  # the router is up within a second; the recorder then sees the run from its start
            rec = subprocess.Popen([MARBLE, "record", str(out), "--connect", router], stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        up.wait()
        result: dict[str, object] = {"recorded": record}
        if rec is not None:
            time.sleep(1.0)  # the last health and deadline reports
            rec.send_signal(signal.SIGTERM)  # (SIGINT is ignored in a background job)
            result["recorder_exit"] = rec.wait(timeout=120)
            counts, claims = counts_and_claims(out)
            result["counts"], result["claims"] = counts, claims
        data = json.loads(report.read_text())
        result.update(miss_rate=data["miss_rate"], p50=data["cycle_latency_us"]["p50"],
                      p99=data["cycle_latency_us"]["p99"], cycles=data["cycles"])
        return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    p.add_argument("--repeat", type=int, default=2, help="pairs of runs")
    p.add_argument("--port", type=int, default=17800)
    args = p.parse_args()
    os.environ.setdefault("CI", "true")
    for i in range(args.repeat):
        order = (False, True) if i % 2 == 0 else (True, False)
        for record in order:
            r = run(args.rate, args.duration, args.port, record)
            label = "with marble record" if record else "without        "
            print(f"pair {i + 1}, {label}: miss {100 * float(r['miss_rate']):.3f} %, p50 {r['p50']:.0f} us, "
                  f"p99 {r['p99']:.0f} us, {r['cycles']} cycles", flush=True)
            if record:
                counts = r["counts"]
                claims = r["claims"]
                assert isinstance(counts, dict) and isinstance(claims, dict)
                states = counts.get("marble/arm1/state", 0)
                print(f"    recorder exit {r['recorder_exit']}; states recorded {states} of the plant's "
                      f"{claims.get('cycles', '?')} cycles (the first recorded: seq {claims.get('first_seq', '?')})")
                for axis in sorted(k for k in claims if k.startswith("axis")):
                    print(f"    {axis}: efforts recorded {counts.get(f'marble/arm1/effort/{axis[4:]}', 0)} of "
                          f"{claims[axis]:.0f} answered")
    return 0


if __name__ == "__main__":
    sys.exit(main())
