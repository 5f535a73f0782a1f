"""Benchmark the full distributed loop against a bare zenoh ping-pong measured in the same run.

Runs ``marble up`` (router, plant, three axes, perception, supervisor; no dashboard) in real time for each
rate and variant, and prints miss rate, cycle latency percentiles, CPU per process and the ratio of the
cycle latency to the ping-pong round trip. Variants run interleaved (A B A B ...) so load on the machine
affects them alike.

    .venv/bin/python benchmarks/loop.py --rates 500,1000,2000 --duration 10
    .venv/bin/python benchmarks/loop.py --rates 1000 --variants default,lowlatency,fifo,lowlatency+fifo --repeat 2
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

VARIANTS = {
    "default": [],
    "lowlatency": ["--lowlatency"],
    "fifo": ["--rt-priority", "50"],  # the default of marble up
    "lowlatency+fifo": ["--lowlatency", "--rt-priority", "50"],
    "nofifo": ["--rt-priority", "0"],
    "pinned": ["--pin-rt", "1"],
    "pinned+lowlatency": ["--pin-rt", "1", "--lowlatency"],
}


def service_name(proc: psutil.Process) -> str:
    try:
        cmd = proc.cmdline()
    except psutil.Error:
        return "?"
    for i, part in enumerate(cmd):
        if part == "-m" and i + 1 < len(cmd):
            name = cmd[i + 1].removeprefix("services.")
            if name == "axis" and "--axis" in cmd:
                name += cmd[cmd.index("--axis") + 1]
            return name
    return "supervisor" if any("marble" in c for c in cmd) else cmd[0]


def run_loop(rate: float, duration: float, extra: list[str], port: int) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        argv = [str(ROOT / ".venv/bin/marble"), "up", "--duration", str(duration), "--rate", str(rate), "--quiet",
                "--no-dashboard", "--report", str(report), "--router", f"tcp/127.0.0.1:{port}",
                "--log-dir", str(Path(tmp) / "logs"), *extra]
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        top = psutil.Process(proc.pid)
        cpu: dict[str, float] = {}
        wall: dict[str, float] = {}
        while proc.poll() is None:
            for p in [top, *top.children(recursive=True)]:
                try:
                    t = p.cpu_times()
                    name = service_name(p) if p.pid != top.pid else "supervisor"
                    cpu[name] = t.user + t.system
                    wall[name] = time.time() - p.create_time()
                except psutil.Error:
                    pass
            time.sleep(0.5)
        if proc.returncode != 0 or not report.exists():
            return {"error": f"marble up exited {proc.returncode}"}
        data = json.loads(report.read_text())
    data["cpu_percent"] = {k: round(100 * cpu[k] / max(wall[k], 1e-9), 1) for k in sorted(cpu)}
    return data


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--rates", default="500,1000,2000", help="comma-separated axis rates, Hz")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    parser.add_argument("--variants", default="default", help=f"comma-separated, of {', '.join(VARIANTS)}")
    parser.add_argument("--repeat", type=int, default=1, help="runs per (rate, variant), interleaved")
    parser.add_argument("--pingpong-count", type=int, default=3000)
    parser.add_argument("--port", type=int, default=17600)
    parser.add_argument("--json", type=Path, default=None, help="also write all results here")
    args = parser.parse_args()
    from pingpong import run_pingpong

    rates = [float(r) for r in args.rates.split(",")]
    variants = args.variants.split(",")
    for v in variants:
        if v not in VARIANTS:
            parser.error(f"unknown variant {v!r}; choose from {', '.join(VARIANTS)}")
    results = []
    print(f"baseline: bare zenoh ping-pong, {args.pingpong_count} round trips ...", flush=True)
    base = run_pingpong(args.pingpong_count, 200, False)
    print(f"  RTT p50 {base['p50_us']:.0f} us  p99 {base['p99_us']:.0f} us", flush=True)
    for rep in range(args.repeat):
        for rate in rates:
            for v in variants:
                print(f"run {rep + 1}/{args.repeat}: {rate:g} Hz, {v}, {args.duration:g} s ...", flush=True)
                r = run_loop(rate, args.duration, VARIANTS[v], args.port)
                r.update({"variant": v, "rate": rate, "repeat": rep})
                results.append(r)
    base_after = run_pingpong(args.pingpong_count, 200, False)
    rtt = (base["p50_us"] + base_after["p50_us"]) / 2
    print(f"baseline again: RTT p50 {base_after['p50_us']:.0f} us; using the mean {rtt:.0f} us\n")
    print(f"{'rate':>6} {'variant':<16} {'miss %':>8} {'p50 us':>7} {'p99 us':>7} {'p99.9':>7} {'max':>7} "
          f"{'p50/RTT':>7}  cpu % per process")
    for r in results:
        if "error" in r:
            print(f"{r['rate']:>6g} {r['variant']:<16} {r['error']}")
            continue
        lat = r["cycle_latency_us"]
        cpu = " ".join(f"{k}={v}" for k, v in r["cpu_percent"].items())
        print(f"{r['rate']:>6g} {r['variant']:<16} {100 * r['miss_rate']:>8.3f} {lat['p50']:>7.0f} {lat['p99']:>7.0f} "
              f"{lat['p999']:>7.0f} {lat['max']:>7.0f} {lat['p50'] / rtt:>7.2f}  {cpu}")
    if args.json:
        args.json.write_text(json.dumps({"pingpong": [base, base_after], "runs": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
