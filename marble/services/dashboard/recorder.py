"""Everything that touches Rerun (rerun-sdk 0.41.0): sinks, blueprint, the logger, and reading ``.rrd`` back.

This is the only module of marble that imports ``rerun`` (tests/test_architecture.py checks it); the rest of
the dashboard and ``marble figure fig5`` import it lazily.

Cost control (the dashboard must stay well under a quarter of a core at a 1 kHz axis rate): the bus callbacks
only append the raw sample to a bounded deque; the dashboard's own thread drains them every ~20 ms (wall),
decodes, and logs the 3D scene at 50 Hz of simulated time, invaders at their own rate, the potential slice at
10 Hz, and every scalar of the batch as one ``send_columns`` call per series. Time is the plant's simulated
time (``PlantState.t_s``) on the ``sim_time`` timeline, so lockstep recordings replay like real-time ones.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from marble.runtime.bus import Sample
from marble.services.dashboard.logic import Batch, DashboardLogic, Scene

APP_ID = "marble"
TIMELINE = "sim_time"
# One send_columns call costs ~150-230 us whatever its length (measured): the count of calls is the cost, so the
# scalar columns go out every 100 ms (about 6 calls), not with every 20 ms drain.
SCALAR_FLUSH_S = 0.1
# Per key: 20 s of efforts at 1 kHz, minutes of observer states (100 Hz; a lockstep run sends them several
# times faster): if the logger stalls, the oldest samples are dropped (and a gap in the states is reported).
BUFFER = {"state": 20_000, "effort": 60_000}
BUFFER_OTHER = 2_000
STEP_MAX = {"state": 100, "effort": 3_000}  # per drain: ~1 s of simulated time

E = {  # entity paths, in one place (the tests and `marble figure fig5` read them back)
    "arm": "world/arm/links", "end_point": "world/arm/end_point",
    "trail": "world/trail", "virtual": "world/command/virtual_position", "target": "world/command/target",
    "avoidance": "world/command/avoidance", "walls": "world/walls", "invaders": "world/invaders",
    "field": "field/potential", "field_ee": "field/end_point", "field_target": "field/target",
    "field_avoid": "field/avoidance", "field_inv": "field/invaders", "mode": "log/mode", "errors": "log/errors",
}
RED, GREEN, BLUE, AMBER, GREY = (220, 60, 60), (60, 170, 90), (70, 110, 220), (240, 170, 40), (40, 40, 40)
LINK_COLOURS = ((150, 150, 160), (200, 200, 210))  # alternating along the chain, so each link stands out
END_POINT_OVER_LINK_M = 0.015  # the end-point's marker is this much wider than the last link's capsule
Series = dict[str, tuple[list[str], list[tuple[int, int, int]]]]  # entity -> (legend per instance, colours)
SERIES: Series = {
    "plots/speed/end_point": (["|v| end-point (m/s)"], [GREY]),
    "plots/speed/energy_bound": (["energy bound of the command in force (m/s)"], [RED]),
    "plots/latency": (["p50 (us)", "p99 (us)", "max (us)"], [BLUE, AMBER, RED]),
    # below 0: inside an invader (the end-point a point, each link a capsule; as the supervisor counts collisions)
    "plots/clearance": (["end-point to the nearest invader (m)", "nearest link to the nearest invader (m)"],
                        [BLUE, AMBER]),
}
AXIS_COLOURS = (RED, GREEN, BLUE, AMBER, (150, 80, 200), (40, 170, 190), (120, 120, 120))
RRP_AXES = ("tau0 azimuth (N m)", "tau1 elevation (N m)", "tau2 slide (N)")


def axis_series(model: str, n: int) -> Series:
    """The per-axis plots of an arm of ``n`` axes: one effort entity per axis, one missed-periods line each."""
    colours = [AXIS_COLOURS[i % len(AXIS_COLOURS)] for i in range(n)]
    names = list(RRP_AXES) if model == "rrp" and n == len(RRP_AXES) else [f"tau{i}" for i in range(n)]
    out: Series = {f"plots/effort/axis{i}": ([names[i]], [colours[i]]) for i in range(n)}
    out["plots/misses"] = ([f"axis{i} missed periods" for i in range(n)], colours)
    return out


def disable_analytics() -> None:
    """No usage analytics from the viewer server in this process: rerun's native pipeline is off when ``CI``
    is set (re_analytics ``native/pipeline.rs``) unless ``FORCE_RERUN_ANALYTICS`` forces it on."""
    os.environ.pop("FORCE_RERUN_ANALYTICS", None)
    os.environ.setdefault("CI", "true")


def viewer_url(web_port: int, grpc_port: int, host: str = "127.0.0.1") -> str:
    return f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{grpc_port}%2Fproxy"


def blueprint() -> rrb.Blueprint:
    recent = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-10.0),
                                  end=rrb.TimeRangeBoundary.cursor_relative())
    plots = [rrb.TimeSeriesView(origin="plots/effort", name="joint efforts", time_ranges=recent),
             rrb.TimeSeriesView(origin="plots/speed", name="end-point speed vs energy bound", time_ranges=recent),
             rrb.TimeSeriesView(origin="plots/clearance", name="clearance to the invaders: end-point, links",
                                time_ranges=recent),
             rrb.TimeSeriesView(origin="plots/latency", name="cycle latency", time_ranges=recent),
             rrb.TimeSeriesView(origin="plots/misses", name="deadline misses per axis", time_ranges=recent),
             rrb.TextLogView(origin="log", name="mode and errors")]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="arm, command and invaders",
                                  eye_controls=rrb.EyeControls3D(position=(1.5, -1.2, 1.15),
                                                                 look_target=(0.45, 0.0, 0.6),
                                                                 eye_up=(0.0, 0.0, 1.0))),
                rrb.Spatial2DView(origin="field", name="commanded potential, vertical plane (Fig. 3c)"),
                row_shares=[3, 2],
            ),
            rrb.Vertical(*plots, row_shares=[2, 2, 2, 2, 2, 2]),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed"),
        collapse_panels=True,
    )


# every path Rerun's web viewer server answers (re_web_viewer_server's send_response); others are 404
VIEWER_FILES = ("/index.html", "/favicon.svg", "/favicon.ico", "/sw.js", "/re_viewer.js", "/re_viewer_bg.wasm",
                "/signed-in.html")


def serve_viewer_files(port: int) -> None:
    """Rerun's web viewer server (the page, its JS and wasm) on ``port``. It listens on every interface and has no
    bind option, so the dashboard runs it in a child process only while it copies the files
    (``python -m marble.services.dashboard.recorder --viewer-files PORT``, which serves until its stdin closes)."""
    disable_analytics()
    rr.serve_web_viewer(web_port=port, open_browser=False)


def open_recording(rrd_path: Path | None, grpc: tuple[str, int] | None, viewer_files_port: int | None = None,
                   name: str = "marble", memory_limit: str = "512MiB") -> rr.RecordingStream:
    """A recording stream to the file ``rrd_path`` and/or a gRPC server on ``grpc = (bind, port)``, with the
    blueprint and the static styles. ``viewer_files_port``: also start Rerun's web viewer server in this
    process (it listens on all interfaces; the dashboard does not, see :func:`serve_viewer_files`)."""
    disable_analytics()
    rec = rr.RecordingStream(APP_ID)
    sinks: list[Any] = []
    if rrd_path is not None:
        rrd_path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd_path)))
    if grpc is not None:
        sinks.append(rr.GrpcServerSink(bind_ip=grpc[0], port=grpc[1], server_memory_limit=memory_limit))
    if not sinks:
        raise ValueError("nothing to log to: give an .rrd path or serve the viewer")
    rec.set_sinks(*sinks)
    rec.send_recording_name(name)
    rec.send_blueprint(blueprint(), make_active=True, make_default=True)
    if viewer_files_port is not None:
        rr.serve_web_viewer(web_port=viewer_files_port, open_browser=False)
    _log_static(rec)
    return rec


def _log_static(rec: rr.RecordingStream) -> None:
    """Styles once, as static data: per frame only positions go over the wire (a third of the cost)."""
    log = rec.log
    log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for path, (names, colours) in SERIES.items():
        log(path, rr.SeriesLines(names=names, colors=colours, widths=1.5), static=True)
    log(E["trail"], rr.LineStrips3D.from_fields(radii=0.004, colors=AMBER), static=True)
    log(E["invaders"], rr.Ellipsoids3D.from_fields(colors=RED, fill_mode="Solid"), static=True)
    log(E["virtual"], rr.Points3D.from_fields(radii=0.015, colors=(80, 200, 255), labels="x0"), static=True)
    log(E["target"], rr.Points3D.from_fields(radii=0.03, colors=GREEN), static=True)
    log(E["avoidance"], rr.Ellipsoids3D.from_fields(colors=(255, 140, 60), fill_mode="MajorWireframe",
                                                   line_radii=0.002), static=True)
    log(E["walls"], rr.Mesh3D.from_fields(albedo_factor=(120, 160, 220, 90)), static=True)
    log(E["field_ee"], rr.Points2D.from_fields(radii=1.2, colors=AMBER, draw_order=30), static=True)
    log(E["field_target"], rr.Points2D.from_fields(radii=1.2, colors=GREEN, draw_order=30), static=True)
    log(E["field_avoid"], rr.LineStrips2D.from_fields(radii=0.3, colors=(255, 140, 60), draw_order=20), static=True)
    log(E["field_inv"], rr.LineStrips2D.from_fields(radii=0.4, colors=RED, draw_order=25), static=True)


class Recorder:
    """Bus samples -> Rerun. ``callbacks()`` are for the bus threads; ``step()`` runs on the dashboard's thread."""

    def __init__(self, rec: rr.RecordingStream, logic: DashboardLogic) -> None:
        self.rec = rec
        self.logic = logic
        self.queues: dict[str, deque[Sample]] = {}
        self._last: dict[str, tuple[bytes, ...]] = {}
        self._pending = Batch()
        self._flushed_s = -math.inf
        # what depends on the model, once: the axes' legends, the links' radii (the model's, what the whole-arm
        # avoidance assumes) and styles; per frame only the capsules' poses and lengths go over the wire
        for path, (names, colours) in axis_series(logic.kin.name, logic.kin.n).items():
            rec.log(path, rr.SeriesLines(names=names, colors=colours, widths=1.5), static=True)
        radii = logic.link_radii_m
        colours = [LINK_COLOURS[i % 2] for i in range(len(radii))]
        rec.log(E["arm"], rr.Capsules3D.from_fields(radii=radii, colors=colours, fill_mode="Solid"), static=True)
        # the end-point sits on the last capsule's axis: a marker wider than that link, or the link hides it
        end_point_radius = (float(radii[-1]) if len(radii) else 0.0) + END_POINT_OVER_LINK_M
        rec.log(E["end_point"], rr.Points3D.from_fields(radii=end_point_radius, colors=AMBER), static=True)

    def callbacks(self, keys: Iterable[tuple[str, str]]) -> dict[str, Callable[[Sample], None]]:
        """``{key_expr: callback}``: each callback is ``deque.append`` (atomic, no lock, no decoding)."""
        out = {}
        for name, key_expr in keys:
            q: deque[Sample] = deque(maxlen=BUFFER.get(name, BUFFER_OTHER))
            self.queues[name] = q
            out[key_expr] = q.append
        return out

    def step(self, now_s: float | None = None, final: bool = False) -> None:
        """Drain (at most STEP_MAX per key, so a backlog is worked off in short steps), log the scene now,
        and the scalar columns when SCALAR_FLUSH_S has passed."""
        drained = {name: [q.popleft() for _ in range(min(len(q), STEP_MAX.get(name, BUFFER_OTHER)))]
                   for name, q in self.queues.items()}
        scene, batch = self.logic.ingest(drained, final=final)
        self._log_scene(scene)
        self._pending.extend(batch)
        now_s = time.monotonic() if now_s is None else now_s
        if now_s - self._flushed_s >= SCALAR_FLUSH_S:
            self._log_batch(self._pending)
            self._pending, self._flushed_s = Batch(), now_s

    def backlog(self) -> int:
        return sum(len(q) for q in self.queues.values())

    def flush(self, budget_s: float = 2.5) -> int:
        """Log what is still buffered (for at most ``budget_s``: a stop must finish within the supervisor's
        timeout, or the file loses its footer), then flush the sinks. Returns the samples left out."""
        end = time.monotonic() + budget_s
        while self.backlog() and time.monotonic() < end:
            self.step(now_s=-math.inf)
        left = self.backlog()
        self.step(now_s=-math.inf, final=True)  # what waited for newer states
        self._log_batch(self._pending)
        self._pending = Batch()
        self.rec.flush()
        return left

    # --- logging ------------------------------------------------------------------------------------------

    def _at(self, t_s: float) -> None:
        self.rec.set_time(TIMELINE, duration=t_s)

    def _changed(self, entity: str, *arrays: np.ndarray) -> bool:
        """False when this entity would be logged with the same arrays as last time (targets, walls...)."""
        key = tuple(a.tobytes() for a in arrays)
        if self._last.get(entity) == key:
            return False
        self._last[entity] = key
        return True

    def _log_scene(self, s: Scene) -> None:
        log = self.rec.log
        for f in s.arm_frames:
            self._at(f.t_s)
            # One entity for the links' capsules and q: one call, not two (the cost is per call).
            caps = f.links
            log(E["arm"], rr.Capsules3D.from_fields(translations=caps.starts, quaternions=caps.rotations,
                                                    lengths=caps.lengths), rr.AnyValues(q=f.q))
            log(E["end_point"], rr.Points3D(f.joints[-1:]))
            if f.trail is not None:
                log(E["trail"], rr.LineStrips3D([f.trail]))
        for inv in s.invader_frames:
            self._at(inv.t_s)
            log(E["invaders"], rr.Ellipsoids3D.from_fields(centers=inv.centres, half_sizes=inv.radii[:, None]
                                                           * np.ones(3), labels=inv.labels), rr.AnyValues(ids=inv.ids))
        for c in s.command_frames:
            self._at(c.t_s)
            if self._changed(E["virtual"], c.x0):
                log(E["virtual"], rr.Points3D([c.x0]))
            if self._changed(E["target"], c.targets):
                log(E["target"], rr.Points3D(c.targets))
            log(E["avoidance"], rr.Ellipsoids3D.from_fields(centers=c.hill_centres,
                                                            half_sizes=c.hill_ranges[:, None] * np.ones(3)))
            if self._changed(E["walls"], c.wall_vertices):
                log(E["walls"], rr.Mesh3D(vertex_positions=c.wall_vertices, triangle_indices=c.wall_triangles))
        for fld in s.field_frames:
            self._at(fld.t_s)
            log(E["field"], rr.DepthImage(fld.phi.astype(np.float32), meter=1.0, colormap="Viridis",
                                          depth_range=fld.phi_range))
            log(E["field_ee"], rr.Points2D([fld.end_point_px]))
            log(E["field_target"], rr.Points2D(fld.targets_px))
            log(E["field_avoid"], rr.LineStrips2D(fld.hill_sections))
            log(E["field_inv"], rr.LineStrips2D(fld.invader_sections))
        for t_s, text, level, entity in s.texts:
            self._at(t_s)
            log(E[entity], rr.TextLog(text, level=level))

    def _log_batch(self, b: Batch) -> None:
        for path, (t, rows) in b.series.items():
            if not t:
                continue
            values = np.asarray(rows, dtype=float)
            columns = rr.Scalars.columns(scalars=values.ravel())
            if values.ndim == 2:  # several series (instances) per entity: one row of `width` scalars per time
                columns = columns.partition([values.shape[1]] * len(t))
            self.rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t))], columns=columns)


# --- reading a recording back (tests, `marble figure fig5`) ------------------------------------------------


def read_rows(path: Path | str, entity: str, component: str) -> tuple[np.ndarray, list[Any]]:
    """All temporal rows of one component of one entity: ``(sim times s (N,), values)`` sorted by time."""
    from rerun.chunk import RrdReader

    times: list[float] = []
    values: list[Any] = []
    chunks = RrdReader(str(path)).stream().filter(content=f"/{entity.strip('/')}", components=component).to_chunks()
    for ch in chunks:
        if ch.is_static:
            continue
        rb = ch.to_record_batch()
        if TIMELINE not in rb.schema.names or component not in rb.schema.names:
            continue
        times += (rb.column(TIMELINE).cast("int64").to_numpy(zero_copy_only=False) * 1e-9).tolist()
        values += rb.column(component).to_pylist()
    order = np.argsort(np.asarray(times), kind="stable")
    return np.asarray(times)[order], [values[i] for i in order]


def read_static(path: Path | str, entity: str, component: str) -> Any:
    """The static value of one component of one entity (a style, the links' radii), ``None`` if there is none."""
    from rerun.chunk import RrdReader

    value = None
    for ch in RrdReader(str(path)).stream().filter(content=f"/{entity.strip('/')}", components=component).to_chunks():
        rb = ch.to_record_batch()
        if ch.is_static and component in rb.schema.names:
            value = rb.column(component).to_pylist()[-1]
    return value


def entity_paths(path: Path | str) -> list[str]:
    from rerun.chunk import RrdReader

    return [str(p) for p in RrdReader(str(path)).store().schema().entity_paths()]


if __name__ == "__main__":
    import sys

    if len(sys.argv) != 3 or sys.argv[1] != "--viewer-files":
        sys.exit("usage: python -m marble.services.dashboard.recorder --viewer-files PORT  (serves until stdin closes)")
    serve_viewer_files(int(sys.argv[2]))
    logging.getLogger(__name__).info("viewer files served")
    sys.stdin.read()
