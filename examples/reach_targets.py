"""Reach three targets in turn and print where the end-point settled at each.

    marble up --scenario free                      # in another shell (or any running marble)
    .venv/bin/python examples/reach_targets.py     # --connect tcp/127.0.0.1:7447 --robot arm1
"""

import argparse

from marble.client import Robot

parser = argparse.ArgumentParser(description="Reach three targets in turn.")
parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router's endpoint")
parser.add_argument("--robot", default="arm1", help="the robot's name (marble up --robot)")
args = parser.parse_args()

with Robot(connect=args.connect, robot=args.robot) as robot:
    print("start: end-point at", robot.wait_for_state().x)
    for target in [(0.55, -0.3, 0.7), (0.55, 0.3, 0.7), (0.4, 0.0, 0.95)]:
        ack = robot.reach(target, settle=True, tol_m=0.03)  # returns once near the target, slow, for 0.2 s
        print(f"task {ack.seq}: target {target} reached, end-point at {ack.state.x}")
