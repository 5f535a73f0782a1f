"""Benchmark the full distributed loop against a bare zenoh ping-pong and the machine's own floor, same run.

Runs ``marble up`` (router, plant, three axes, perception, supervisor; no dashboard) in real time for each
rate and variant, and prints miss rate, cycle latency percentiles, CPU per process, the hypervisor's steal time
and the ratio of the cycle latency to the ping-pong round trip. Variants run interleaved (A B, then B A, ...) so
load on the machine affects them alike and none always runs first. Baselines, before and after the runs:

- ping-pong back to back (the next ping as soon as the pong is back: warm CPUs) and paced at the loop's rate
  (one ping per period: the CPUs idle in between, as they do in the loop);
- the same paced ping-pong run with the loop's settings (marble's zenoh runtime, callbacks on zenoh's thread,
  SCHED_FIFO: benchmarks/pingpong.py --as-loop);
- the loop's shape in bare zenoh: paced, one ping answered by three pong processes that only echo it, run with
  the loop's settings (benchmarks/pingpong.py --pongs 3 --as-loop). Its round trip is what the plant and three
  axes cost with no work in them; the share of its round trips longer than a period is the miss rate of a loop
  that does nothing;
- the cyclic floor (benchmarks/cyclic.py): a real-time thread that only wakes at each tick. The ticks it wakes
  more than a period late are deadlines no loop could have met on this machine in that minute.

    .venv/bin/python benchmarks/loop.py --rates 500,1000,2000 --duration 10
    .venv/bin/python benchmarks/loop.py --rates 1000 --variants default,lowlatency,fifo,lowlatency+fifo --repeat 2

A/B against another commit in the same run: make a clone with its own venv, then name it with ``--tree``; every
(rate, variant) runs once per tree, interleaved (this tree is ``this``):

    d=$(mktemp -d) && git clone -q . $d && git -C $d checkout -q REV && (cd $d && scripts/setup)
    .venv/bin/python benchmarks/loop.py --rates 1000 --duration 20 --repeat 3 --tree before=$d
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

# name: (marble up arguments, environment). marble's default ZENOH_RUNTIME is one runtime with one thread
# (marble.runtime.zenoh_bus.RUNTIME_DEFAULT); "()" is zenoh's own default (two receive workers, reactors apart)
VARIANTS: dict[str, tuple[list[str], dict[str, str]]] = {
    "default": ([], {}),
    "lowlatency": (["--lowlatency"], {}),
    "fifo": (["--rt-priority", "50"], {}),  # the default of marble up
    "lowlatency+fifo": (["--lowlatency", "--rt-priority", "50"], {}),
    "nofifo": (["--rt-priority", "0"], {}),
    "pinned": (["--pin-rt", "1"], {}),
    "pinned+lowlatency": (["--pin-rt", "1", "--lowlatency"], {}),
    "zenoh-default": ([], {"ZENOH_RUNTIME": "()"}),
    "zenoh-rx1": ([], {"ZENOH_RUNTIME": "(rx: (worker_threads: 1))"}),
    "no-batching": (["--zenoh-config", str(ROOT / "benchmarks/zenoh/no-batching.json5")], {}),
    "shm": (["--zenoh-config", str(ROOT / "benchmarks/zenoh/shm-small.json5")], {}),
    # another arm: the 7-axis Panda, one process per axis, or four axes per process (issue 16)
    "panda": (["--model", "panda"], {}),
    "panda-g4": (["--model", "panda", "--axes-per-worker", "4"], {}),
    "ur5": (["--model", "ur5"], {}),
}


def run_loop(rate: float, duration: float, extra: list[str], port: int,
             env: dict[str, str] | None = None, tree: Path = ROOT) -> dict[str, object]:
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        argv = [str(tree / ".venv/bin/marble"), "up", "--duration", str(duration), "--rate", str(rate), "--quiet",
                "--no-dashboard", "--report", str(report), "--router", f"tcp/127.0.0.1:{port}",
                "--log-dir", str(Path(tmp) / "logs"), *extra]
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=tree,
                                env={**os.environ, **(env or {})})
        cpu = TreeCpu(proc.pid)
        while proc.poll() is None:
            cpu.sample()
            time.sleep(0.5)
        if proc.returncode != 0 or not report.exists():
            return {"error": f"marble up exited {proc.returncode}"}
        data = json.loads(report.read_text())
    data["cpu_percent"] = cpu.percent_by_service()
    return data


def _shape(r: dict[str, float]) -> str:
    return (f"RTT p50 {r['p50_us']:.0f}  p99 {r['p99_us']:.0f}  p99.9 {r['p999_us']:.0f} us; "
            f"{100 * r['over_period']:.3f} % longer than a period")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--rates", default="500,1000,2000", help="comma-separated axis rates, Hz")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    parser.add_argument("--variants", default="default", help=f"comma-separated, of {', '.join(VARIANTS)}")
    parser.add_argument("--repeat", type=int, default=1, help="runs per (rate, variant), interleaved")
    parser.add_argument("--pingpong-count", type=int, default=3000)
    parser.add_argument("--cyclic-seconds", type=float, default=10.0, help="length of each cyclic-floor run")
    parser.add_argument("--port", type=int, default=17600)
    parser.add_argument("--json", type=Path, default=None, help="also write all results here")
    parser.add_argument("--tree", action="append", default=[], metavar="NAME=DIR",
                        help="also run the marble of another checkout (with its own .venv), interleaved")
    args = parser.parse_args()
    trees = {"this": ROOT}
    for spec in args.tree:
        name, _, path = spec.partition("=")
        if not path or not (Path(path) / ".venv/bin/marble").exists():
            parser.error(f"--tree {spec!r}: expected NAME=DIR with DIR/.venv/bin/marble (run scripts/setup there)")
        trees[name] = Path(path).resolve()
    from cyclic import describe, run_cyclic
    from pingpong import run_pingpong

    from marble.runtime.service import hold_cpu_wake_latency

    # the loop's real-time services hold it; the baselines must run under the same condition
    print(f"benchmark: {hold_cpu_wake_latency()}", flush=True)

    rates = [float(r) for r in args.rates.split(",")]
    variants = args.variants.split(",")
    for v in variants:
        if v not in VARIANTS:
            parser.error(f"unknown variant {v!r}; choose from {', '.join(VARIANTS)}")
    results = []
    print(f"baseline: bare zenoh ping-pong, {args.pingpong_count} round trips, back to back and paced ...", flush=True)
    base = run_pingpong(args.pingpong_count, 200, False)
    paced = run_pingpong(args.pingpong_count, 200, False, period_s=1.0 / rates[0])
    print(f"  back to back RTT p50 {base['p50_us']:.0f} us  p99 {base['p99_us']:.0f} us; paced at {rates[0]:g} Hz "
          f"RTT p50 {paced['p50_us']:.0f} us  p99 {paced['p99_us']:.0f} us", flush=True)
    paced_loop = [run_pingpong(args.pingpong_count, 200, period_s=1.0 / rates[0], as_loop=True)]
    print(f"  paced, with the loop's settings: {_shape(paced_loop[0])}", flush=True)
    shape = [run_pingpong(args.pingpong_count, 200, period_s=1.0 / rates[0], pongs=3, as_loop=True)]
    print(f"  the loop's shape (1 ping, 3 pongs, the loop's settings) at {rates[0]:g} Hz: {_shape(shape[0])}",
          flush=True)
    floor = [run_cyclic(rates[0], args.cyclic_seconds)]
    print(f"  cyclic floor at {rates[0]:g} Hz: {describe(floor[0])}", flush=True)
    arms = [(v, tree_name, tree) for v in variants for tree_name, tree in trees.items()]
    for rep in range(args.repeat):
        for rate in rates:
            # each repeat starts one arm later (A B C, B C A, C A B, ...): with as many repeats as arms, every arm
            # runs once in every place of the order, so the place (first after the baselines, or after a heavier
            # run) biases none of them
            shift = rep % len(arms)
            for v, tree_name, tree in arms[shift:] + arms[:shift]:
                label = v if len(trees) == 1 else f"{v}@{tree_name}"
                print(f"run {rep + 1}/{args.repeat}: {rate:g} Hz, {label}, {args.duration:g} s ...", flush=True)
                extra, env = VARIANTS[v]
                t0, st0 = time.monotonic(), steal_ticks()
                r = run_loop(rate, args.duration, extra, args.port, env, tree)
                r["steal_pct"] = steal_percent(st0, time.monotonic() - t0)
                r.update({"variant": label, "rate": rate, "repeat": rep})
                results.append(r)
    base_after = run_pingpong(args.pingpong_count, 200, False)
    paced_after = run_pingpong(args.pingpong_count, 200, False, period_s=1.0 / rates[0])
    paced_loop.append(run_pingpong(args.pingpong_count, 200, period_s=1.0 / rates[0], as_loop=True))
    shape.append(run_pingpong(args.pingpong_count, 200, period_s=1.0 / rates[0], pongs=3, as_loop=True))
    floor.append(run_cyclic(rates[0], args.cyclic_seconds))
    rtt = (base["p50_us"] + base_after["p50_us"]) / 2
    rtt_paced = (paced["p50_us"] + paced_after["p50_us"]) / 2
    rtt_loop = (paced_loop[0]["p50_us"] + paced_loop[1]["p50_us"]) / 2
    rtt_shape = (shape[0]["p50_us"] + shape[1]["p50_us"]) / 2
    print(f"baseline again: back to back RTT p50 {base_after['p50_us']:.0f} us, paced {paced_after['p50_us']:.0f} us;"
          f" using the means {rtt:.0f} / {rtt_paced:.0f} us")
    print(f"  paced with the loop's settings again: {_shape(paced_loop[1])}; using the mean p50 {rtt_loop:.0f} us")
    print(f"  the loop's shape again: {_shape(shape[1])}; using the mean p50 {rtt_shape:.0f} us")
    print(f"  cyclic floor again: {describe(floor[1])}\n")
    print(f"{'rate':>6} {'variant':<16} {'miss %':>8} {'p50 us':>7} {'p99 us':>7} {'p99.9':>7} {'max':>7} "
          f"{'p50/RTT':>7} {'/paced':>6} {'/loop':>6} {'/shape':>6} {'steal%':>6}  cpu % per process")
    for r in results:
        if "error" in r:
            print(f"{r['rate']:>6g} {r['variant']:<16} {r['error']}")
            continue
        lat = r["cycle_latency_us"]
        cpu = " ".join(f"{k}={v}" for k, v in r["cpu_percent"].items()) + f" total={sum(r['cpu_percent'].values()):.1f}"
        print(f"{r['rate']:>6g} {r['variant']:<16} {100 * r['miss_rate']:>8.3f} {lat['p50']:>7.0f} {lat['p99']:>7.0f} "
              f"{lat['p999']:>7.0f} {lat['max']:>7.0f} {lat['p50'] / rtt:>7.2f} {lat['p50'] / rtt_paced:>6.2f} "
              f"{lat['p50'] / rtt_loop:>6.2f} {lat['p50'] / rtt_shape:>6.2f} {r['steal_pct']:>6.2f}  {cpu}")
    print("\n/paced: against the paced ping-pong; /loop: the same with the loop's settings; /shape: against the loop's"
          " shape (3 pongs)")
    if args.json:
        args.json.write_text(json.dumps({"pingpong": [base, base_after], "pingpong_paced": [paced, paced_after],
                                         "pingpong_paced_as_loop": paced_loop, "loop_shape": shape,
                                         "cyclic_floor": floor, "runs": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
