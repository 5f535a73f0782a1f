"""``marble experiment contact``: a wall, the virtual position in it, and the interface force that results."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from marble.core import arm as arm_model
from marble.tools.experiment.harness import Loop, spring_damper

Arr = NDArray[np.float64]


# --- contact ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContactSetup:
    """A wall ``x = wall_x_m`` in front of the arm (solid beyond; outward normal ``(-1, 0, 0)``), the arm at
    elevation 0 and height ``shoulder_height``; phases in simulated time (s)."""

    wall_x_m: float = 0.65
    wall_k_n_per_m: float = 2e4
    depth_m: float = 0.01  # the virtual position this far into the wall
    k_high_n_per_m: float = 1000.0
    k_low_n_per_m: float = 250.0
    b_normal_ns_per_m: float = 100.0
    k_across_n_per_m: float = 3000.0
    b_across_ns_per_m: float = 200.0
    start_radius_m: float = 0.64  # 1 cm in front of the wall
    slide_m: float = 0.05  # along the wall (world y)
    slide_speed_mps: float = 0.05
    settle_s: float = 1.5
    window_s: float = 0.5

    def series_force(self, k: float) -> float:
        """Steady normal force of the commanded spring in series with the wall: ``k d k_w / (k + k_w)``."""
        return k * self.depth_m * self.wall_k_n_per_m / (k + self.wall_k_n_per_m)

    def phases(self) -> list[tuple[str, float, float]]:
        """(name, start, end) in simulated seconds: press, slide along the wall, hold there, press softer."""
        slide = self.slide_m / self.slide_speed_mps
        t1 = self.settle_s
        t2 = t1 + slide
        t3 = t2 + self.settle_s
        return [("press", 0.0, t1), ("slide", t1, t2), ("hold", t2, t3), ("soft", t3, t3 + self.settle_s)]


@dataclass(frozen=True)
class ContactPhase:
    name: str
    k_n_per_m: float
    force_mean_n: float  # normal interface force (PlantState.f_contact along the outward normal), last window
    force_std_n: float
    force_min_n: float
    force_max_n: float
    predicted_n: float  # k d k_w / (k + k_w)
    rigid_n: float  # k d
    y_m: float  # end-point along the wall at the end of the phase


def run_contact(setup: ContactSetup, loop: Loop, timeout_s: float = 120.0) -> list[ContactPhase]:
    """Press, slide, hold and press softer against the wall in the real loop (``loop`` already started)."""
    arm = arm_model.ArmParams(slide_mass_kg=loop.slide_mass_kg)
    z = arm.shoulder_height_m
    normal = np.array([-1.0, 0.0, 0.0])
    phases = setup.phases()
    t_end = phases[-1][2]
    x_in = setup.wall_x_m + setup.depth_m

    def target(t: float) -> tuple[float, tuple[float, float, float], tuple[float, float, float]]:
        name, t0, _ = next(p for p in phases if t < p[2]) if t < t_end else phases[-1]
        if name == "press":
            return setup.k_high_n_per_m, (x_in, 0.0, z), (0.0, 0.0, 0.0)
        if name == "slide":
            u = setup.slide_speed_mps
            return setup.k_high_n_per_m, (x_in, u * (t - t0), z), (0.0, u, 0.0)
        k = setup.k_high_n_per_m if name == "hold" else setup.k_low_n_per_m
        return k, (x_in, setup.slide_m, z), (0.0, 0.0, 0.0)

    def send(t: float) -> int:
        k, x0, v0 = target(t)
        stiff, damp = spring_damper(normal, k, setup.b_normal_ns_per_m, setup.k_across_n_per_m,
                                    setup.b_across_ns_per_m)
        return loop.command(x0, stiff, damp, v0, label=f"contact k={k:.0f}")

    loop.wait_axes(send(0.0))
    wall = f"-1,0,0,{-setup.wall_x_m!r},{setup.wall_k_n_per_m!r}"  # "=": argparse takes "-1,..." for an option
    loop.start_plant(f"--q0=0,0,{setup.start_radius_m!r}", f"--wall={wall}", f"--duration={t_end + 0.05!r}")
    last_sent: tuple[float, object] = (-1.0, None)

    def poll() -> None:
        nonlocal last_sent
        t = loop.sim_time()
        key = target(max(t, 0.0))
        if t >= 0 and (key != last_sent[1] and t - last_sent[0] > 0.005):  # <= 200 Hz of simulated time
            send(t)
            last_sent = (t, key)

    trace = loop.wait_plant(timeout_s=timeout_s, poll=poll, interval_s=0.002)
    force = trace.f_contact @ normal  # the wall pushes out of the wall: positive while in contact
    out = []
    for name, t0, t1 in phases:
        start = t0 + 0.2 if name == "slide" else t1 - setup.window_s  # the slide: all of it once it is moving
        w = (trace.t_s >= start) & (trace.t_s < t1)
        k = target(t0)[0]
        f = force[w]
        out.append(ContactPhase(name=name, k_n_per_m=k, force_mean_n=float(f.mean()), force_std_n=float(f.std()),
                                force_min_n=float(f.min()), force_max_n=float(f.max()),
                                predicted_n=setup.series_force(k), rigid_n=k * setup.depth_m,
                                y_m=float(trace.x[w][-1, 1])))
    return out
