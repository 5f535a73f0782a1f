"""``python benchmarks/dashboard.py``: what the dashboard costs at the real-time axis rate (psutil).

Starts a dashboard (serving the viewer, as `marble up` does; optionally recording) and then ``marble up
--no-dashboard`` in real time, on their own router port and robot name so they meet no other run; waits until
the loop runs, then reads the CPU time of every process over ``--seconds`` of wall time. Prints one line per
process and the dashboard's share of one core. The figures move with what else the machine runs: compare
variants (``--no-efforts``) side by side, in one sitting.

``--frames N``: instead, the cost of one 3D arm frame in-process, no bus and no loop: ``N`` observer states of
``--model`` at random joints, each one frame, decided (``DashboardLogic.ingest``) and logged (``Recorder``) to an
.rrd file. Prints the caller's wall time per frame (deciding, logging) and the process's CPU time per frame
(rerun's own threads and the file sink included), best of ``--rounds``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import psutil

from marble.runtime.config import free_port
from marble.tools.soak.data import service_name as soak_service_name


def service_name(proc: psutil.Process) -> str | None:
    try:
        return soak_service_name(proc.cmdline())
    except psutil.Error:
        return None


@contextlib.contextmanager
def _health_watch(router: str, robot: str) -> Iterator[dict[str, float]]:
    """The dashboard's latest health figures (messages logged so far, simulated time), kept up to date."""
    import msgspec

    from marble.messages import keys
    from marble.messages import types as T
    from marble.runtime import BusConfig, open_bus

    figures: dict[str, float] = {}
    dec = msgspec.msgpack.Decoder(T.Health)
    bus = open_bus(BusConfig(mode="client", connect=(router,)))
    sub = bus.subscribe(keys.health(robot, "dashboard"), lambda s: figures.update(dec.decode(s.payload).figures))
    try:
        yield figures
    finally:
        sub.close()
        bus.close()


def _stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, sig)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def measure(seconds: float, rate_hz: float, efforts: bool, rrd: Path | None, model: str = "rrp"
            ) -> dict[str, float]:
    logs = Path(tempfile.mkdtemp(prefix="marble-cost-"))
    router, robot = f"tcp/127.0.0.1:{free_port()}", f"cost{os.getpid()}"
    dash_argv = [sys.executable, "-m", "marble.services.dashboard", "--robot", robot, "--connect", router,
                 "--web-port", str(free_port()), "--grpc-port", str(free_port()), "--model", model]
    dash_argv += (["--efforts"] if efforts else []) + (["--rrd", str(rrd)] if rrd else [])
    up_argv = [sys.executable, "-m", "marble", "up",
               "--no-dashboard", "--duration", str(seconds + 30), "--rate", str(rate_hz), "--router", router,
               "--robot", robot, "--model", model, "--quiet", "--log-dir", str(logs)]
    with open(logs / "dashboard.log", "w") as dlog, open(logs / "up.log", "w") as ulog:
        dash = subprocess.Popen(dash_argv, stdout=dlog, stderr=subprocess.STDOUT, start_new_session=True)
        up = subprocess.Popen(up_argv, stdout=ulog, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            deadline = time.monotonic() + 90
            while "supervisor ready" not in (logs / "up.log").read_text():
                if time.monotonic() > deadline or up.poll() is not None or dash.poll() is not None:
                    raise RuntimeError(f"the run did not start; see {logs}")
                time.sleep(0.2)
            time.sleep(2.0)  # let every service settle
            procs = {n: p for p in psutil.Process(up.pid).children(recursive=True) if (n := service_name(p))}
            procs["dashboard"] = psutil.Process(dash.pid)
            with _health_watch(router, robot) as figures:
                time.sleep(1.0)
                before = dict(figures)
                start = {n: sum(p.cpu_times()[:2]) for n, p in procs.items()}
                t0 = time.monotonic()
                time.sleep(seconds)
                wall = time.monotonic() - t0
                shares = {}
                for n, p in procs.items():
                    with contextlib.suppress(psutil.Error):  # a child that died (and was restarted) is left out
                        shares[n] = (sum(p.cpu_times()[:2]) - start[n]) / wall
                after = dict(figures)
            for k in ("state_logged", "effort_logged", "sim_time_s"):  # what the dashboard did meanwhile, per s
                shares[f"rate:{k}"] = (after.get(k, 0.0) - before.get(k, 0.0)) / wall
            return shares
        finally:
            _stop(up)
            _stop(dash, signal.SIGTERM)


def frame_cost(model: str, frames: int, rounds: int) -> dict[str, float]:
    """Per 3D arm frame, best of ``rounds``: ``decide_us``, ``log_us`` (the caller's wall time) and ``cpu_us``
    (the process's CPU time, the file flushed)."""
    import numpy as np

    from marble.messages import types as T
    from marble.messages.boundary import Boundary
    from marble.messages.codec import encode
    from marble.robot.arm import arm_model
    from marble.runtime.bus import Sample
    from marble.services.dashboard import recorder
    from marble.services.dashboard.logic import ARM_PERIOD_S, DashboardLogic

    kin = arm_model(model)
    rng = np.random.default_rng(0)
    stride = round(ARM_PERIOD_S * 1000)  # periods at 1 kHz between two frames: every state draws one
    zero = (0.0,) * kin.n
    samples = []
    for k in range(frames):
        q = tuple(float(v) for v in rng.uniform(kin.q_min, kin.q_max))
        st = T.PlantState(seq=k * stride, t_s=k * stride / 1000, stamp_s=0.0, q=q, qd=zero, x=kin.fk(q),
                          v=(0.0, 0.0, 0.0), tau=zero)
        samples.append(Sample("marble/cost/observe", encode(st)))
    best: dict[str, float] = {}
    for _ in range(rounds):
        with tempfile.TemporaryDirectory(prefix="marble-frame-") as tmp:
            rec = recorder.open_recording(Path(tmp) / "frames.rrd", None, name=f"frame cost {model}")
            logic = DashboardLogic(Boundary("bench"), model=model)
            r = recorder.Recorder(rec, logic)
            rec.flush()
            decide = log = 0.0
            cpu0 = time.process_time()
            for s in samples:
                t0 = time.perf_counter()
                scene, _ = logic.ingest({"state": [s]})
                t1 = time.perf_counter()
                r._log_scene(scene)  # what Recorder.step does with the scene (the scalars aside)
                log += time.perf_counter() - t1
                decide += t1 - t0
            rec.flush()
            cpu = time.process_time() - cpu0
            rec.disconnect()
            if logic.counts["state"] != frames:
                raise RuntimeError(f"{logic.counts['state']} of {frames} states decoded")
        for name, v in (("decide_us", decide), ("log_us", log), ("cpu_us", cpu)):
            best[name] = min(best.get(name, float("inf")), 1e6 * v / frames)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(prog="benchmarks/dashboard.py", description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window, s (default: %(default)s)")
    parser.add_argument("--rate", type=float, default=1000.0, help="axis rate, Hz (default: %(default)s)")
    parser.add_argument("--no-efforts", action="store_true", help="the dashboard without the effort plots")
    parser.add_argument("--rrd", type=Path, default=None, help="also record (the cost includes the file sink)")
    parser.add_argument("--model", default="rrp", help="the arm run and drawn (default: %(default)s)")
    parser.add_argument("--frames", type=int, default=0, metavar="N",
                        help="measure one 3D arm frame in-process over N frames instead (no loop)")
    parser.add_argument("--rounds", type=int, default=5, help="with --frames: best of (default: %(default)s)")
    args = parser.parse_args()
    if args.frames:
        cost = frame_cost(args.model, args.frames, args.rounds)
        print(f"{args.model}: one 3D arm frame costs {cost['decide_us']:.0f} us to decide + {cost['log_us']:.0f} us "
              f"to log (wall, caller), {cost['cpu_us']:.0f} us of CPU in all (best of {args.rounds} x "
              f"{args.frames} frames)")
        return 0
    load = os.getloadavg()[0]
    shares = measure(args.seconds, args.rate, not args.no_efforts, args.rrd, args.model)
    for name, share in sorted(shares.items()):
        if not name.startswith("rate:"):
            print(f"{name:12s} {100 * share:6.1f} % of one core")
    states, efforts, sim = (shares.get(f"rate:{k}", 0.0) for k in ("state_logged", "effort_logged", "sim_time_s"))
    print(f"the dashboard logged {states:.0f} observer states/s and {efforts:.0f} efforts/s "
          f"({sim:.2f} s of simulated time per s)")
    dash = shares.get("dashboard")
    if dash is None:
        print("no dashboard process found", file=sys.stderr)
        return 1
    print(f"dashboard{' (no efforts)' if args.no_efforts else ''}: {100 * dash:.1f} % of one core over "
          f"{args.seconds:g} s at {args.rate:g} Hz (budget 25 %; load average {load:.1f} at the start)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
