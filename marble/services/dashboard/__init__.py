"""Dashboard: a live Rerun view of the arm, its command and the loop's health; never on the real-time path.

Reads ``marble/<robot>/observe`` (PlantState, the observers' ~100 Hz copy of the state), ``.../effort/*``
(AxisEffort, 3 kHz; left out with ``efforts=False``), ``.../command/impedance`` (ImpedanceCommand),
``.../invaders`` (Invaders), ``.../deadline`` (DeadlineReport), ``.../health/*`` (Health) and ``.../error``
(ErrorReport). Writes ``.../health/dashboard``, liveliness ``.../alive/dashboard``, and ``.../error`` for a
message it cannot decode.

It logs to Rerun (``recorder.py``, the only module of marble that imports rerun) and serves the web viewer
on this machine; its ready line is ``dashboard ready (...) open http://127.0.0.1:WEB/?url=rerun%2Bhttp%3A%2F
%2F127.0.0.1%3AGRPC%2Fproxy``. With ``rrd_path`` the session is also recorded (``rerun PATH`` opens it).
No phone-home: rerun's native analytics are off in this process (``recorder.disable_analytics``), and the
page is served behind a Content-Security-Policy that keeps the browser on this machine (``webview.py``).
It runs at normal scheduling, nice 5, whatever its parent runs at (``leave_realtime``).
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from marble.core.arm import ArmParams
from marble.messages import types as T
from marble.runtime.bus import Bus
from marble.runtime.service import CommonConfig, ServiceShell

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from marble.services.dashboard.recorder import Recorder
    from marble.services.dashboard.webview import ViewerServer

LOG_PERIOD_S = 0.02  # wall time between two drains of the bus buffers (scalars are batched per drain)


@dataclass(frozen=True, slots=True)
class DashboardConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    rrd_path: Path | None = None
    serve: bool = True  # gRPC server + web viewer; False: only record to rrd_path
    bind: str = "127.0.0.1"  # where the viewer page and the gRPC (data) server listen; 0.0.0.0: other hosts too
    web_port: int = 9090
    grpc_port: int = 9876
    arm: ArmParams = field(default_factory=ArmParams)
    plant_wall: tuple[tuple[float, float, float], float] | None = None  # (normal, offset_m): drawn as a wall
    model: str = "rrp"  # the robot drawn (a shipped model or a URDF path)
    efforts: bool = False  # also subscribe to the 3 kHz effort keys (else: the applied efforts from observe)


def port_or_free(port: int, bind: str) -> int:
    """``port`` if it can be bound on ``bind``, else (or for 0) a free one: another run may hold the default."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((bind, port))
        except OSError:
            s.bind((bind, 0))
        return int(s.getsockname()[1])


def listening(port: int, timeout_s: float = 3.0) -> bool:
    """Whether this process listens on TCP ``port`` within ``timeout_s`` (a server started on another thread)."""
    import psutil

    me = psutil.Process()
    deadline = time.monotonic() + timeout_s
    while True:
        if any(c.status == psutil.CONN_LISTEN and c.laddr and c.laddr.port == port
               for c in me.net_connections(kind="tcp")):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)


def leave_realtime(nice: int = 5) -> str:
    """Normal scheduling, nice ``nice``, for every thread of this process: the dashboard must never compete
    with the loop. A parent running SCHED_FIFO (the embedded supervisor) hands its policy to its children, and
    threads inherit it (numpy's BLAS pool already runs when ``main`` starts). Lowering needs no privilege;
    threads started afterwards (bus, rerun) inherit the lowered policy."""
    demoted = 0
    for tid in (int(t) for t in os.listdir("/proc/self/task")):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                demoted += 1
            os.setpriority(os.PRIO_PROCESS, tid, max(nice, os.getpriority(os.PRIO_PROCESS, tid)))
    return f"normal scheduling, nice {nice}" + (f"; left SCHED_FIFO in {demoted} threads" if demoted else "")


def copy_viewer_files(viewer: ViewerServer) -> None:
    """Rerun's viewer files into ``viewer``, from Rerun's server run in a child process for the copy only: that
    server listens on every interface, so it must not outlive the copy (a second or two, the wasm is 43 MB)."""
    from marble.services.dashboard.recorder import VIEWER_FILES

    port = port_or_free(0, "127.0.0.1")
    child = subprocess.Popen([sys.executable, "-m", "marble.services.dashboard.recorder", "--viewer-files", str(port)],
                             stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        viewer.copy_from(port, VIEWER_FILES)
    finally:
        assert child.stdin is not None
        child.stdin.close()
        try:
            child.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def main(config: DashboardConfig, bus: Bus | None = None) -> int:
    scheduling = leave_realtime()
    from marble.services.dashboard import recorder
    from marble.services.dashboard.logic import DashboardLogic, subscriptions
    from marble.services.dashboard.webview import ViewerServer

    viewer: ViewerServer | None = None
    grpc: tuple[str, int] | None = None
    url = ""
    if config.serve:
        grpc = (config.bind, port_or_free(config.grpc_port, config.bind))
        try:  # bound here, so the address it advertises is its own; taken since the check: another free one
            viewer = ViewerServer(config.bind, port_or_free(config.web_port, config.bind), None, grpc[1])
        except OSError:
            viewer = ViewerServer(config.bind, 0, None, grpc[1])
        copy_viewer_files(viewer)
        host = {"127.0.0.1": "127.0.0.1", "0.0.0.0": socket.gethostname()}.get(config.bind, config.bind)
        url = recorder.viewer_url(viewer.port, grpc[1], host)
    with ServiceShell(config.common, "dashboard", bus) as shell:
        rec = recorder.open_recording(config.rrd_path, grpc, name=f"marble {shell.robot}")
        if grpc is not None and not listening(grpc[1]):
            # Rerun's server binds on its own thread and only logs a failure: another dashboard took the port
            # between the check and the bind. Advertising it would show that one's robot; a restart takes a free one.
            log.error("the Rerun data port %d was taken by another process before this dashboard could bind it "
                      "(another robot's dashboard?): not advertising it; exiting so that a restart takes a free "
                      "port (or give --grpc-port another port)", grpc[1])
            rec.disconnect()
            if viewer is not None:
                viewer.close()
            return 1
        if viewer is not None:
            viewer.start()
        logic = DashboardLogic(shell.boundary, config.arm, config.plant_wall, config.model)
        rr_logger = recorder.Recorder(rec, logic)
        subs = [shell.bus.subscribe(k, cb)
                for k, cb in rr_logger.callbacks(subscriptions(shell.robot, config.efforts)).items()]
        failed = threading.Event()
        thread = threading.Thread(target=_log_loop, args=(rr_logger, shell.stop, failed), name="dashboard-log",
                                  daemon=True)
        thread.start()
        where = f"open {url}" if config.serve else "no viewer served"
        shell.scheduling = scheduling  # what the ready line reports
        shell.announce(where + (f"; recording to {config.rrd_path}" if config.rrd_path else ""))

        def status() -> tuple[T.Status, str, dict[str, float]]:
            figures = {f"{k}_logged": float(v) for k, v in logic.counts.items()}
            figures["sim_time_s"] = logic.t_now
            figures["states_missed"] = float(logic.states_missed)
            figures["backlog"] = float(rr_logger.backlog())
            return "ok", where, figures

        try:
            shell.run_until_stopped(status)
        finally:
            for s in subs:
                s.close()
            shell.stop.set()
            thread.join(timeout=2.0)
            if not thread.is_alive() and not failed.is_set():
                left = rr_logger.flush()  # the backlog (bounded in time), the last scalars, the file sink
                if left:
                    log.warning("stopped with %d samples not yet logged (it had fallen behind)", left)
            rec.disconnect()
            if viewer is not None:
                viewer.close()
    return 1 if failed.is_set() else 0


def _log_loop(rr_logger: Recorder, stop: threading.Event, failed: threading.Event) -> None:
    """The dashboard's own thread: drain, decode, log, every LOG_PERIOD_S; a failure stops the service."""
    next_t = time.monotonic()
    try:
        while not stop.is_set():
            rr_logger.step()
            next_t = max(next_t + LOG_PERIOD_S, time.monotonic() - LOG_PERIOD_S)
            stop.wait(max(0.0, next_t - time.monotonic()))
    except Exception:
        log.exception("the logger failed; stopping (the supervisor restarts it)")
        failed.set()
        stop.set()
