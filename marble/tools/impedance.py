"""``marble impedance optimal|static``: choose an impedance from the task (Part III)."""

from __future__ import annotations

import argparse
import json

from marble.tools.args import positive


def cmd_impedance_optimal(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    from marble.core.impedance import optimal_impedance

    o = optimal_impedance(args.mass, args.force_tol, args.position_tol, args.velocity_tol)
    if args.json:
        print(json.dumps({"k": o.k, "b": o.b, "zeta": o.zeta}))
    else:
        vtol = "" if args.velocity_tol is None else f", Vtol = {args.velocity_tol:g} m/s"
        print(f"optimal impedance for m = {args.mass:g} kg, Ftol = {args.force_tol:g} N, "
              f"Xtol = {args.position_tol:g} m{vtol}:")
        print(f"  stiffness k = {o.k:.6g} N/m       (Ftol / Xtol)")
        print(f"  damping   b = {o.b:.6g} N s/m     (sqrt(2 k m{' + (Ftol/Vtol)^2' if vtol else ''}))")
        print(f"  damping ratio zeta = {o.zeta:.4f}")
    return 0


def cmd_impedance_static(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    from marble.core.impedance import manipulation_impedance, power_transfer_impedance

    if args.task == "manipulate":
        if args.weight is None:
            _.error("--task manipulate needs --weight P (the weight of motion error against force)")
        z = manipulation_impedance(args.admittance, args.weight)
        rule = "Z = p Y (manipulation: impedance proportional to the environment's admittance)"
    else:
        z = power_transfer_impedance(args.admittance)
        rule = "Z Y = 1 (power transfer: impedance matched to the environment)"
    if args.json:
        print(json.dumps({"z": z, "task": args.task}))
    else:
        print(f"{rule}\n  Z = {z:.6g} N s/m for Y = {args.admittance:g} m/(N s)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    imp = sub.add_parser("impedance", help="choose an impedance from the task (Part III)")
    imp_sub = imp.add_subparsers(dest="kind", metavar="KIND", required=True)
    opt = imp_sub.add_parser("optimal", help="k, b minimising force and position error under white noise",
                             description="k_opt = Ftol/Xtol, b_opt = sqrt(2 k m) (+ (Ftol/Vtol)^2 with a "
                                         "velocity tolerance), damping ratio 0.707 without one.")
    opt.add_argument("--mass", type=positive, required=True, help="mass along the axis, kg")
    opt.add_argument("--force-tol", type=positive, required=True, help="force tolerance Ftol, N")
    opt.add_argument("--position-tol", type=positive, required=True, help="position tolerance Xtol, m")
    opt.add_argument("--velocity-tol", type=positive, default=None, help="velocity tolerance Vtol, m/s")
    opt.add_argument("--json", action="store_true", help="print JSON with keys k, b, zeta")
    opt.set_defaults(handler=cmd_impedance_optimal)
    st = imp_sub.add_parser("static", help="Z = p Y (manipulate) or Z Y = 1 (transport)")
    st.add_argument("--admittance", type=positive, required=True, help="environment admittance Y, m/(N s)")
    st.add_argument("--weight", type=positive, default=None, help="weight p of motion error (manipulate)")
    st.add_argument("--task", choices=("manipulate", "transport"), required=True)
    st.add_argument("--json", action="store_true", help="print JSON with key z")
    st.set_defaults(handler=cmd_impedance_static)
