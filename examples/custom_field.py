"""A custom potential field, notebook style: build an ImpedanceCommand by hand, a valley at a target and a hill on
the way there, and keep it in force for a few seconds (run it cell by cell, ``# %%``, in an editor that knows them).

    .venv/bin/python examples/custom_field.py --connect tcp/127.0.0.1:7447 --robot arm1 --seconds 3

The axis workers apply ``F = K (x0 - x) + B (v0 - v) - grad(valley + hill)(x)``. While the supervisor runs (``marble
up``) its own command, every 20 ms, replaces this one: the axes acknowledge each copy, but to feel the field run the
plant and the axis workers without a supervisor (``python -m marble.services.<name>``, docs/deploy.md).
"""

# %% connect
import argparse
import time

from marble.client import Hill, ImpedanceCommand, Robot, Valley

parser = argparse.ArgumentParser(description="Keep a valley-and-hill impedance command in force.")
parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the router's endpoint")
parser.add_argument("--robot", default="arm1", help="the robot's name (marble up --robot)")
parser.add_argument("--seconds", type=float, default=3.0, help="how long to keep it in force (default: %(default)s)")
args = parser.parse_args()

robot = Robot(connect=args.connect, robot=args.robot)
here = robot.wait_for_state().x
print("end-point at", tuple(round(c, 3) for c in here))

# %% the surface: a valley at the target, a hill half-way there, damping 30 N s/m in every direction
target = (0.55, 0.2, 0.75)
midway = tuple((a + b) / 2 for a, b in zip(here, target, strict=True))
command = ImpedanceCommand(
    seq=0, stamp_s=0.0,  # the client fills both in
    ttl_s=0.25,  # the axes hold (damping only) 0.25 s after the last copy arrived
    x0=target,  # no stiffness: the valley pulls, x0 only names the rest point
    damping=((30.0, 0.0, 0.0), (0.0, 30.0, 0.0), (0.0, 0.0, 30.0)),
    fields=[Valley(centre=target, k=300.0, fmax=15.0), Hill(centre=midway, height=3.0, range=0.1)],
    label="custom field",
)

# %% keep it in force: re-sent every ttl/2 with a fresh stamp until the handle is closed
with robot.impedance(command) as handle:
    print(f"command {handle.seq} acknowledged by {', '.join(handle.ack.by)}")
    time.sleep(args.seconds)
print(f"sent {handle.sent} copies in {args.seconds:g} s; end-point now at",
      tuple(round(c, 3) for c in robot.wait_for_state().x))

# %% done
robot.close()
