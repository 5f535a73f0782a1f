"""Where a cycle's CPU goes: marble's loop per process, per thread and per library, in us of CPU per cycle, beside
the floors measured in the same run.

Runs, in this order (floors before and after the loop, so a machine that changes speed shows it):

1. the loop's shape over plain Unix datagram sockets in Python (benchmarks/unixshape.py): 1 ping, 3 pongs;
2. the same shape in bare zenoh-python with marble's runtime setting (benchmarks/pingpong.py --as-loop --pongs 3);
3. ``marble up`` in real time (router, plant, three axes, perception, supervisor; no dashboard). Over a steady
   window it reads every thread's CPU time (/proc/PID/task/TID/stat) and, with ``--perf`` (``perf record``),
   splits each process's CPU by library: zenoh (its Rust core), the kernel (syscalls, wake-ups, loopback TCP),
   the Python interpreter (marble's own Python code and the standard library), Exudyn, msgspec, numpy, pinocchio
   and the rest. perf itself is not free: on a 2-core machine it took a core and more and the loop missed a
   quarter of its periods while it sampled, so its split is of a disturbed loop (the per-thread table is not);
4. the two floors again.

    .venv/bin/python benchmarks/anatomy.py --rate 1000 --seconds 15
    .venv/bin/python benchmarks/anatomy.py --rate 1000 --seconds 15 --json out/anatomy.json
    .venv/bin/python benchmarks/anatomy.py --rate 1000 --seconds 10 --perf

Per cycle = CPU time over the window divided by the cycles in it (rate x window): at 1 kHz, 10 us per cycle is 1 %
of a core. The ratios at the end compare marble's total with each floor of the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from unixshape import run_unixshape  # noqa: E402

from marble.tools.soak.data import service_name  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")
# perf's shared objects -> the part of the work they do
LIBRARIES = (
    ("zenoh", re.compile(r"zenoh")),
    ("kernel", re.compile(r"\[kernel|\[vdso")),
    ("exudyn", re.compile(r"exudyn")),
    ("msgspec", re.compile(r"msgspec|_core\.cpython")),
    ("numpy", re.compile(r"numpy|openblas|_multiarray|_umath")),
    ("pinocchio", re.compile(r"pinocchio|eigenpy|coal|boost|cmeel")),
    ("python", re.compile(r"python3|libpython|^python")),
    ("libc", re.compile(r"libc\.|libm\.|ld-linux|libpthread|libgcc|libstdc")),
)


def _library(dso: str) -> str:
    for name, pattern in LIBRARIES:
        if pattern.search(dso):
            return name
    return "other"


def thread_cpu(pids: dict[int, str]) -> dict[tuple[str, str], float]:
    """CPU seconds so far of every thread of ``pids`` (pid -> service): (service, thread) -> seconds. The main
    thread is "main"; the others by their name (zenoh's runtime threads, the plant's clock, Python's own)."""
    out: dict[tuple[str, str], float] = defaultdict(float)
    for pid, service in pids.items():
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            try:
                with open(f"/proc/{pid}/task/{tid}/stat") as f:
                    stat = f.read()
            except OSError:
                continue
            comm = stat[stat.index("(") + 1:stat.rindex(")")]
            fields = stat.rsplit(")", 1)[1].split()
            name = "main" if int(tid) == pid else re.sub(r"[-_:]?\d+$", "", comm) or comm
            out[(service, name)] += (int(fields[11]) + int(fields[12])) / CLK_TCK
    return out


def family(top: int) -> dict[int, str]:
    """pid -> service for ``marble up`` (the supervisor) and its children."""
    out = {top: "supervisor"}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid != top:
                continue
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = [p.decode() for p in f.read().split(b"\0") if p]
        except OSError:
            continue
        name = service_name(cmd)
        if name is not None:
            out[int(pid)] = name
    return out


def perf_split(pids: dict[int, str], seconds: float, out_dir: Path) -> dict[str, dict[str, float]] | None:
    """service -> library -> share of that service's samples, from ``perf record`` over ``seconds``; None without
    perf (or where it may not sample)."""
    perf = shutil.which("perf")
    if perf is None:
        return None
    data = out_dir / "perf.data"
    try:
        rec = subprocess.run([perf, "record", "-q", "-F", "499", "-o", str(data), "-p", ",".join(map(str, pids)),
                              "--", "sleep", str(seconds)], capture_output=True, text=True, timeout=seconds + 30.0)
    except subprocess.TimeoutExpired:  # (seen here: perf spinning on after its workload ended)
        return None
    if rec.returncode != 0 or not data.exists():
        return None
    rep = subprocess.run([perf, "report", "-i", str(data), "--stdio", "--no-children", "--sort", "pid,dso",
                          "--percent-limit", "0"], capture_output=True, text=True)
    samples: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for line in rep.stdout.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+(\d+):\S*\s+(.+?)\s*$", line)
        if m and int(m.group(2)) in pids:
            samples[pids[int(m.group(2))]][_library(m.group(3))] += float(m.group(1))
    return {svc: {lib: v / sum(libs.values()) for lib, v in libs.items()} for svc, libs in samples.items()
            if sum(libs.values()) > 0}


def zenoh_shape(rate: float, seconds: float) -> dict[str, Any]:
    """benchmarks/pingpong.py --as-loop --pongs 3, paced at ``rate``: its round trips and the CPU of its four
    processes over the measured part (the first six seconds, start-up and warm-up, left out). Its ping sleeps a
    period after each round trip, so it runs a little slower than ``rate``: its cost per round trip is its CPU over
    its own round trips per second (1 / (period + mean round trip))."""
    count = int(rate * (seconds + 2.0))
    proc = subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / "pingpong.py"), "--as-loop", "--json",
                             "--pongs", "3", "--count", str(count), "--period-ms", str(1000.0 / rate)],
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    samples: list[tuple[float, dict[int, float]]] = []  # (time, pid -> CPU seconds)
    while proc.poll() is None:
        samples.append((time.monotonic(), _cpu(_tree(proc.pid))))
        time.sleep(0.25)
    out, _ = proc.communicate()
    r = dict(json.loads(out.strip().splitlines()[-1]))
    # The window: from 6 s in (start-up, warm-up) to the last sample in which every process of its first one still
    # ran (the pongs exit before the ping: a sum over fewer processes would fall).
    steady = [s for s in samples if s[0] >= samples[0][0] + 6.0] if samples else []
    if steady and len(steady[0][1]) >= 4:
        first = steady[0]
        last = [s for s in steady if set(first[1]) <= set(s[1])][-1]
        if last[0] > first[0]:
            r["cpu_cores"] = sum(last[1][p] - first[1][p] for p in first[1]) / (last[0] - first[0])
            r["us_per_round_trip"] = 1e6 * r["cpu_cores"] * (1.0 / rate + 1e-6 * r["mean_us"])
    r["shape"] = "bare zenoh 1->3->1 (marble's runtime)"
    return r


def _tree(top: int) -> list[int]:
    pids, frontier = [top], [top]
    while frontier:
        parent = frontier.pop()
        try:
            with open(f"/proc/{parent}/task/{parent}/children") as f:
                kids = [int(k) for k in f.read().split()]
        except OSError:
            kids = []
        pids += kids
        frontier += kids
    return pids


def _cpu(pids: list[int]) -> dict[int, float]:
    out = {}
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            out[pid] = (int(fields[11]) + int(fields[12])) / CLK_TCK
        except OSError:
            pass
    return out


def run_marble(rate: float, seconds: float, use_perf: bool) -> dict[str, Any]:
    warm = 6.0
    with tempfile.TemporaryDirectory(prefix="marble-anatomy-") as tmp:
        report = Path(tmp) / "report.json"
        from marble.runtime.config import free_port

        argv = [str(ROOT / ".venv/bin/marble"), "up", "--duration", str(warm + seconds + 3.0), "--rate", str(rate),
                "--quiet", "--no-dashboard", "--report", str(report), "--router", f"tcp/127.0.0.1:{free_port()}",
                "--log-dir", str(Path(tmp) / "logs")]
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            t_end = time.monotonic() + 90.0
            while time.monotonic() < t_end and proc.poll() is None and len(family(proc.pid)) < 7:
                time.sleep(0.5)
            time.sleep(warm)  # past start-up: steady cycles
            pids = family(proc.pid)
            t0, before = time.monotonic(), thread_cpu(pids)
            split = perf_split(pids, seconds, Path(tmp)) if use_perf else None
            if split is None:
                time.sleep(max(0.0, seconds - (time.monotonic() - t0)))
            window = time.monotonic() - t0
            after = thread_cpu(pids)
            proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        r = json.loads(report.read_text()) if report.exists() else {}
    cycles = rate * window
    per_thread = {f"{svc}/{th}": 1e6 * (after[(svc, th)] - before.get((svc, th), 0.0)) / cycles
                  for svc, th in after}
    per_service: dict[str, float] = defaultdict(float)
    for key, us in per_thread.items():
        per_service[key.split("/", 1)[0]] += us
    return {"window_s": window, "cycles": cycles, "miss_rate": r.get("miss_rate"),
            "latency_p50_us": (r.get("cycle_latency_us") or {}).get("p50"),
            "per_thread_us": dict(sorted(per_thread.items())), "per_service_us": dict(per_service),
            "libraries": split}


ORDER = ("plant", "axis0", "axis1", "axis2", "supervisor", "perception", "router")
LIB_ORDER = ("zenoh", "kernel", "python", "exudyn", "msgspec", "numpy", "pinocchio", "libc", "other")


def table(m: dict[str, Any]) -> str:
    libs = m["libraries"]
    rows = ["| process | us CPU per cycle | % of a core | threads (us per cycle) |"
            + (" " + " | ".join(LIB_ORDER) + " |" if libs else ""),
            "|---|---|---|---|" + ("---|" * len(LIB_ORDER) if libs else "")]
    total = 0.0
    for svc in ORDER:
        us = m["per_service_us"].get(svc)
        if us is None:
            continue
        total += us
        threads = ", ".join(f"{k.split('/', 1)[1]} {v:.0f}" for k, v in
                            sorted(m["per_thread_us"].items(), key=lambda kv: -kv[1])
                            if k.startswith(svc + "/") and v >= 1.0)
        row = f"| {svc} | {us:.0f} | {us * m['rate_hz'] / 1e4:.1f} | {threads} |"
        if libs:
            share = libs.get(svc, {})
            row += " " + " | ".join(f"{us * share.get(lib, 0.0):.0f}" for lib in LIB_ORDER) + " |"
        rows.append(row)
    rows.append(f"| all | {total:.0f} | {total * m['rate_hz'] / 1e4:.1f} | |" + (" |" * len(LIB_ORDER) if libs else ""))
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=1000.0, help="the loop's rate, Hz (default: %(default)s)")
    parser.add_argument("--seconds", type=float, default=15.0,
                        help="measured window of each run (default: %(default)s)")
    parser.add_argument("--perf", action="store_true",
                        help="also split each process's CPU by library with perf record (it disturbs the loop)")
    parser.add_argument("--json", type=Path, help="also write every figure to this file")
    args = parser.parse_args(argv)
    rate, seconds = args.rate, args.seconds
    print(f"anatomy at {rate:g} Hz, {seconds:g} s windows: floors, marble, floors", flush=True)
    floors: dict[str, list[dict[str, Any]]] = {"unix": [], "zenoh": []}

    def run_floors() -> None:
        u = run_unixshape(rate, seconds)
        floors["unix"].append(u)
        print(f"  {u['shape']}: CPU {100 * u['cpu_cores']:.0f} % of a core, RTT p50 {u['p50_us']:.0f} us, "
              f"{100 * u['over_period']:.2f} % over a period", flush=True)
        z = zenoh_shape(rate, seconds)
        floors["zenoh"].append(z)
        print(f"  {z['shape']}: CPU {100 * z.get('cpu_cores', float('nan')):.0f} % of a core, RTT p50 "
              f"{z['p50_us']:.0f} us, {100 * z['over_period']:.2f} % over a period", flush=True)

    run_floors()
    m = run_marble(rate, seconds, args.perf)
    m["rate_hz"] = rate
    print(f"  marble up: miss {100 * (m['miss_rate'] or 0):.3f} %, cycle p50 {m['latency_p50_us']} us", flush=True)
    run_floors()
    total_us = sum(m["per_service_us"].get(s, 0.0) for s in ORDER)
    print()
    print(table(m))
    if m["libraries"] is None and args.perf:
        print("(no split by library: perf is missing or may not sample here)")
    print()
    for runs in floors.values():
        us = [r.get("us_per_round_trip", 1e6 * r.get("cpu_cores", float("nan")) / rate) for r in runs]
        print(f"floor {runs[0]['shape']}: {' / '.join(f'{u:.0f}' for u in us)} us CPU per round trip (before / "
              f"after); marble's loop is {' / '.join(f'{total_us / u:.2f}' for u in us)}x that per cycle")
    sp = m["per_service_us"].get("supervisor", 0.0) + m["per_service_us"].get("perception", 0.0)
    print(f"supervisor + perception: {sp:.0f} us per cycle = {sp * rate / 1e4:.1f} % of a core")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"marble": m, "floors": floors}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
