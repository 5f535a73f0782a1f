"""How many 1 kHz arms fit on this machine: N complete marble systems at once on one zenoh network.

For each count in ``--counts``, starts one router and that many ``marble up --no-router`` (plant, three axes,
perception, supervisor; no dashboard) side by side, each with its own robot name and all connected to that
router, so every service of every robot is a peer of one zenoh network (``--network separate``: each
``marble up`` with its own router instead, N networks). Runs them in real time for ``--duration`` and prints
every robot's miss rate and cycle latency, the CPU of all their processes together (router included), and the
steal time. A count fits when every robot's miss rate stays near the single robot's.

    .venv/bin/python benchmarks/robots.py --counts 1,2,3 --duration 20
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from machine import TreeCpu, steal_percent, steal_ticks  # noqa: E402

from marble.runtime.config import not_listening  # noqa: E402


def start_router(port: int, log: Path, timeout_s: float = 30.0) -> subprocess.Popen[bytes]:
    """The one router of the network, listening once a TCP connection to it opens."""
    with log.open("wb") as out:
        proc = subprocess.Popen([str(ROOT / ".venv/bin/python"), "-m", "marble.services.router", "--listen",
                                 f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        if not_listening(f"tcp/127.0.0.1:{port}") is None:
            return proc
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"the router did not listen on tcp/127.0.0.1:{port} within {timeout_s:g} s; see {log}")


def run_robots(n: int, rate: float, duration: float, base_port: int, one_network: bool) -> dict[str, object]:
    """Start ``n`` systems at once (on one router, or each with its own), wait for them all; their reports, CPU
    (cores) and steal time."""
    with tempfile.TemporaryDirectory() as tmp:
        router = start_router(base_port, Path(tmp) / "router.log") if one_network else None
        procs = []
        try:
            for i in range(n):
                port = base_port if one_network else base_port + i
                argv = [str(ROOT / ".venv/bin/marble"), "up", "--duration", str(duration), "--rate", str(rate),
                        "--quiet", "--no-dashboard", "--robot", f"bench{i}", "--report", f"{tmp}/r{i}.json",
                        "--router", f"tcp/127.0.0.1:{port}", "--log-dir", f"{tmp}/logs{i}",
                        *(["--no-router"] if one_network else [])]
                procs.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
            cpu = TreeCpu(*(p.pid for p in procs), *([router.pid] if router else []))
            t0, st0 = time.monotonic(), steal_ticks()
            while any(p.poll() is None for p in procs):
                cpu.sample()
                time.sleep(0.5)
            wall = time.monotonic() - t0
            steal = steal_percent(st0, wall)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
                    p.wait()
            if router is not None:
                router.terminate()
                router.wait()
        reports = []
        for i, p in enumerate(procs):
            path = Path(f"{tmp}/r{i}.json")
            reports.append(json.loads(path.read_text()) if p.returncode == 0 and path.exists()
                           else {"error": f"marble up exited {p.returncode}"})
    return {"robots": n, "network": "one" if one_network else "separate", "reports": reports,
            "cpu_cores": cpu.cores(wall), "steal_pct": steal}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--counts", default="1,2,3", help="robot counts to try (default: %(default)s)")
    p.add_argument("--rate", type=float, default=1000.0, help="axis rate, Hz (default: %(default)s)")
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run (default: %(default)s)")
    p.add_argument("--network", choices=("one", "separate"), default="one",
                   help="one: every robot on one router (one zenoh network); separate: each marble up with its "
                   "own router (default: %(default)s)")
    p.add_argument("--port", type=int, default=17700,
                   help="the router's port; with --network separate the first of N (default: %(default)s)")
    p.add_argument("--json", type=Path, default=None, help="also write all results here")
    args = p.parse_args(argv)
    results = []
    for n in (int(c) for c in args.counts.split(",")):
        where = "on one zenoh network" if args.network == "one" else "each with its own router"
        print(f"{n} robot(s) at {args.rate:g} Hz for {args.duration:g} s, {where} ...", flush=True)
        r = run_robots(n, args.rate, args.duration, args.port, args.network == "one")
        results.append(r)
        reports: list[dict] = r["reports"]  # type: ignore[assignment]
        for i, rep in enumerate(reports):
            if "error" in rep:
                print(f"  robot {i}: {rep['error']}")
                continue
            lat = rep["cycle_latency_us"]
            print(f"  robot {i}: miss {100 * rep['miss_rate']:.3f} %  latency p50/p99/p99.9 {lat['p50']:.0f}/"
                  f"{lat['p99']:.0f}/{lat['p999']:.0f} us  {rep['cycles']} cycles  collisions {rep['collisions']}")
        print(f"  all processes: {r['cpu_cores']:.2f} cores of {os.cpu_count()}; steal {r['steal_pct']:.2f} %",
              flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
