"""Hold a point against pushes: ask for a force and a position tolerance and let the supervisor choose the
impedance (the dynamic optimum, Hogan 1985: k = Ftol/Xtol and b = sqrt(2 k m), damping ratio 0.707, per eigen-axis
of the end-point inertia m). Print what it chose, then how far the end-point strays while held.

    .venv/bin/python examples/hold_against_push.py --connect tcp/127.0.0.1:7447 --robot arm1

Nothing pushes a simulated arm unless the plant is started with ``--noise S`` (white-noise end-point force); a
real one, push it by hand. A target far from the arm is reached first, then held (the supervisor's detail then says
``hold (reaching the target first)``, and ``hold`` once the spring is in force).
"""

import argparse
import math
import time

from marble.client import Robot

parser = argparse.ArgumentParser(description="Hold a point with the optimal impedance for two tolerances.")
parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router's endpoint")
parser.add_argument("--robot", default="arm1", help="the robot's name (marble up --robot)")
parser.add_argument("--force-tol", type=float, default=10.0, help="force tolerance Ftol, N (default: %(default)s)")
parser.add_argument("--position-tol", type=float, default=0.02,
                    help="position tolerance Xtol, m (default: %(default)s)")
parser.add_argument("--seconds", type=float, default=2.0, help="how long to watch the hold (default: %(default)s)")
args = parser.parse_args()
target = (0.55, 0.0, 0.75)

with Robot(connect=args.connect, robot=args.robot) as robot:
    robot.wait_for_state()
    ack = robot.hold(target, force_tol=args.force_tol, position_tol=args.position_tol)
    print(f"hold task {ack.seq} acknowledged by the supervisor: Ftol {args.force_tol} N, Xtol {args.position_tol} m")

    # the choice is in the supervisor's health once the spring is in force (the detail then starts with "hold,")
    health = robot.wait_for_health("supervisor", lambda h: h.detail.startswith("hold,"), timeout=30.0)
    f = health.figures
    for i in range(3):
        print(f"eigen-axis {i}: m = {f[f'axis{i}_mass_kg']:.3f} kg  k = {f[f'axis{i}_k_n_per_m']:.1f} N/m  "
              f"b = {f[f'axis{i}_b_ns_per_m']:.2f} N s/m  zeta = {f[f'axis{i}_zeta']:.3f}")

    worst, end = 0.0, time.monotonic() + args.seconds
    while time.monotonic() < end:
        worst = max(worst, math.dist(robot.wait_for_state().x, target))
    print(f"held {args.seconds:g} s: the end-point strayed at most {1000 * worst:.1f} mm from the target")
