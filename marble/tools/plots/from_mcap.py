"""The dashboard's frames from a ``marble record`` file, for ``marble figure fig5 --from run.mcap``.

The recorded messages are handed, in receive order, to the dashboard's own logic (``DashboardLogic.ingest``, the
part without Rerun), and the frames it returns are kept as the dashboard's recorder logs them (the target only when
it changes). So a figure from an ``.mcap`` is the figure from the ``.rrd`` a dashboard would have written from the
same bus traffic (up to Rerun's float32 storage of positions).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from marble.messages import keys
from marble.messages.boundary import Boundary
from marble.messages.codec import JSON
from marble.runtime.bus import Sample
from marble.runtime.memory import key_expr_matches
from marble.services.dashboard.logic import DashboardLogic, Scene, subscriptions
from marble.tools.record import channels, mcapfile

Arr = NDArray[np.float64]
BATCH_NS = 500_000_000  # receive time per ingest call (the dashboard drains every 20 ms; the logic does not care)


@dataclass
class SceneRows:
    ee_t: Arr
    ee_x: Arr  # (N, 3)
    inv_t: Arr
    centres: list[Arr] = field(default_factory=list)  # (k, 3) per invader frame
    radii: list[Arr] = field(default_factory=list)  # (k,)
    tgt_t: Arr = field(default_factory=lambda: np.zeros(0))
    targets: list[Arr] = field(default_factory=list)  # (n, 3) valley centres per change


def _robot(plan: mcapfile.Plan) -> str:
    robots = sorted({channels.robot_of(k) for k in plan.counts
                     if k in (keys.observe(channels.robot_of(k)), keys.state(channels.robot_of(k)))})
    if len(robots) != 1:
        raise ValueError(f"{plan.path}: the figure needs the states of one robot; the recording has "
                         f"{'those of ' + ', '.join(robots) if robots else 'none'} (record marble/<robot>/**)")
    return robots[0]


def scene_rows(path: Path | str) -> SceneRows:
    try:
        plan = mcapfile.check(path)
    except mcapfile.BadRecording as exc:
        raise ValueError(str(exc)) from None
    robot = _robot(plan)
    subs = subscriptions(robot, efforts=False)
    if keys.observe(robot) not in plan.counts:  # recorded only the 1 kHz states: the logic takes them as well
        subs = [(n, keys.state(robot) if n == "state" else k) for n, k in subs]
    route: dict[str, str | None] = {}
    logic = DashboardLogic(Boundary("figure"))
    rows = SceneRows(np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    ee_t: list[float] = []
    ee_x: list[Arr] = []
    inv_t: list[float] = []
    tgt_t: list[float] = []
    last_targets: bytes | None = None

    def take(scene: Scene) -> None:
        nonlocal last_targets
        for f in scene.arm_frames:
            ee_t.append(f.t_s)
            ee_x.append(np.asarray(f.joints[-1], dtype=float))  # the end-point: the last point of any chain
        for inv in scene.invader_frames:
            inv_t.append(inv.t_s)
            rows.centres.append(np.asarray(inv.centres, dtype=float).reshape(-1, 3))
            rows.radii.append(np.asarray(inv.radii, dtype=float))
        for c in scene.command_frames:
            if c.targets.tobytes() != last_targets:  # as the recorder logs it: on change only
                last_targets = c.targets.tobytes()
                tgt_t.append(c.t_s)
                rows.targets.append(np.asarray(c.targets, dtype=float).reshape(-1, 3))

    batch: dict[str, list[Sample]] = {}
    batch_end = None
    for log_ns, key, data in mcapfile.read(plan.path):
        if key not in route:
            route[key] = next((n for n, expr in subs if key_expr_matches(expr, key)), None)
        name = route[key]
        if name is None:
            continue
        if batch_end is None:
            batch_end = log_ns + BATCH_NS
        elif log_ns > batch_end:
            take(logic.ingest(batch)[0])
            batch, batch_end = {}, log_ns + BATCH_NS
        batch.setdefault(name, []).append(Sample(key, data, JSON))
    take(logic.ingest(batch, final=True)[0])
    rows.ee_t, rows.inv_t, rows.tgt_t = np.asarray(ee_t), np.asarray(inv_t), np.asarray(tgt_t)
    rows.ee_x = np.asarray(ee_x, dtype=float).reshape(-1, 3)
    return rows
