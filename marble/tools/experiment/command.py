"""``marble experiment optimal|contact``: Part III measured in the running loop (see :mod:`marble.tools.experiment`).

This module is the edge: arguments, progress, and the files (CSV, JSON, PNG) written into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from marble.tools.experiment import ContactPhase, ContactSetup, OptimalReport


# --- optimal ----------------------------------------------------------------------------------------------


def cmd_optimal(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from marble.core import impedance
    from marble.tools import experiment as ex

    setup = ex.OptimalSetup(mass_kg=args.mass, force_tol_n=args.force_tol, position_tol_m=args.position_tol,
                            noise_n2s=args.noise, grid=args.grid, span=args.span, duration_s=args.duration,
                            settle_s=args.settle, var_duration_s=args.var_duration, seed=args.seed,
                            radius_m=args.radius)
    try:
        setup.check()
    except ValueError as exc:
        parser.error(str(exc))
    opt = setup.optimum()
    axis, mass = setup.radial_axis()
    ix, iv = ex.correlation_integrals(setup.mass_kg, opt.k, opt.b)
    bx, bv = ex.loop_bias(setup.mass_kg, opt.k, opt.b, setup.period_s)
    need = ex.needed_duration(setup.mass_kg, opt.k, opt.b, setup.period_s, setup.var_tol, setup.sigmas)
    var_run = setup.var_run_s()
    ks, bs = setup.grid_values()
    print(f"axis: the radial axis (prismatic slide) at q0 = {setup.q0}: direction {np.round(axis, 6).tolist()}, "
          f"end-point eigen-mass {mass:g} kg (plant and axis workers run with --slide-mass {setup.mass_kg:g})")
    cost = impedance.expected_cost_rate(mass, opt.k, opt.b, setup.noise_n2s, setup.force_tol_n, setup.position_tol_m)
    print(f"predicted optimum: k = Ftol/Xtol = {opt.k:.1f} N/m, b = sqrt(2 k m) = {opt.b:.2f} N s/m, "
          f"zeta {opt.zeta:.3f}; cost rate {cost:.3f}")
    print(f"grid {setup.grid} x {setup.grid}: k {np.round(ks, 1).tolist()} N/m, b {np.round(bs, 2).tolist()} N s/m; "
          f"noise S = {setup.noise_n2s:g} N^2 s along the axis, seed {setup.seed} at every point")
    print(f"run length: cost over {setup.duration_s:g} s after {setup.settle_s:g} s at every point; at the optimum "
          f"the variances need int rho^2 = {ix * 1e3:.1f} ms (X), {iv * 1e3:.1f} ms (V) and the 1 kHz loop adds "
          f"{100 * bx:+.1f} %, {100 * bv:+.1f} %: {setup.sigmas:g} sigma + bias <= {100 * setup.var_tol:g} % "
          f"needs {need:.0f} s; running {var_run:g} s there")
    print(f"about {ex.estimated_sim_s(setup):.0f} s of simulated time in all", flush=True)
    out: Path = args.out
    report = ex.run_optimal(setup, out / "logs", progress=lambda line: print(line, flush=True))
    paths = write_optimal(report, out)
    print_verdict(report)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0 if report.passed else 1


def print_verdict(report: OptimalReport) -> None:
    c = report.checks
    m, v, loop = c["minimum"], c["variances"], c["loop"]
    print(f"{'PASS' if m['passed'] else 'FAIL'} minimum: measured at k {m['measured_k_n_per_m']:.1f} N/m, "
          f"b {m['measured_b_ns_per_m']:.2f} N s/m (cost {m['cost_at_minimum']:.3f}, theory "
          f"{m['theory_at_minimum']:.3f}); predicted k {m['predicted_k_n_per_m']:.1f}, "
          f"b {m['predicted_b_ns_per_m']:.2f} (grid step x{m['grid_step_factor']:.2f})")
    if "var_x_over_theory" in v:
        print(f"{'PASS' if v['passed'] else 'FAIL'} variances at the optimum over {v['run_s']:.0f} s: "
              f"var X = {v['var_x_over_theory']:.3f} x S/(2bk) (+-{100 * v['rel_std_x']:.1f} % sampling, "
              f"{100 * v['sampled_loop_bias_x']:+.1f} % 1 kHz loop), var V = {v['var_v_over_theory']:.3f} x S/(2bm) "
              f"(+-{100 * v['rel_std_v']:.1f} %, {100 * v['sampled_loop_bias_v']:+.1f} %); tolerance "
              f"{100 * v['tolerance']:g} %")
        if report.var_run_s < report.var_needed_s:
            print(f"     note: {report.var_run_s:g} s is shorter than the {report.var_needed_s:.0f} s a sound "
                  f"{100 * v['tolerance']:g} % test needs (--var-duration): this verdict is only indicative")
    else:
        print(f"FAIL variances: {v['reason']}")
    print(f"{'PASS' if loop['passed'] else 'FAIL'} loop: X follows the ideal 1 kHz mass-spring-damper's response "
          f"to the recorded force within {100 * loop['max_twin_error']:.2f} % rms at every point; states under the "
          f"point's command: >= {100 * loop['min_cmd_in_force']:.2f} %; {loop['states_missing']} states missed by "
          f"the recorder, {loop['deadline_misses']} of {loop['cycles']} cycles closed without every effort; "
          f"{report.wall_s:.0f} s wall")


def write_optimal(report: OptimalReport, out: Path) -> list[Path]:
    from marble.tools.experiment import iter_rows

    out.mkdir(parents=True, exist_ok=True)
    rows = list(iter_rows(report))
    csv_path, json_path, png_path = out / "optimal.csv", out / "optimal.json", out / "optimal_cost.png"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    doc = {
        "setup": asdict(report.setup),
        "axis": {"name": "radial (prismatic slide) at azimuth 0, elevation 0", "q0": list(report.setup.q0),
                 "direction": list(report.axis), "mass_kg": report.axis_mass_kg},
        "predicted": asdict(report.optimum),
        "variance_run": {"run_s": report.var_run_s, "needed_s": report.var_needed_s,
                         "rule": f"{report.setup.sigmas:g} standard errors + sampled-loop bias <= "
                                 f"{report.setup.var_tol:g}; standard error sqrt(4 int rho^2 / T)"},
        "checks": report.checks,
        "passed": report.passed,
        "wall_s": report.wall_s,
        "points": rows,
    }
    json_path.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    save_figure(draw_cost_surface(report), png_path)
    return [csv_path, json_path, png_path]


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON: {type(o)}")


def draw_cost_surface(report: OptimalReport) -> Figure:
    """Measured and theoretical cost rate over the grid (log axes), the predicted optimum marked."""
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    s, n = report.setup, report.setup.grid
    ks, bs = s.grid_values()
    measured, theory = np.full((n, n), np.nan), np.full((n, n), np.nan)
    for p in report.points:
        measured[p.i, p.j], theory[p.i, p.j] = p.cost, p.cost_theory
    lo, hi = float(np.nanmin([measured, theory])), float(np.nanmax([measured, theory]))
    norm = LogNorm(vmin=lo, vmax=hi)
    middle = math.sqrt(lo * hi)
    fig = Figure(figsize=(11.0, 5.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    opt = report.optimum
    m = report.checks["minimum"]
    for ax, data, title in ((axes[0], measured, "measured in the loop"), (axes[1], theory, "theory")):
        mesh = ax.pcolormesh(_edges(ks), _edges(bs), data.T, norm=norm, cmap="viridis", shading="flat")
        ax.set_xscale("log")
        ax.set_yscale("log")
        for i in range(n):
            for j in range(n):
                ax.text(ks[i], bs[j], f"{data[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if data[i, j] < middle else "black")  # viridis: dark when low
        ax.plot([opt.k], [opt.b], marker="*", markersize=18, color="red", markeredgecolor="white",
                linestyle="none", label=f"predicted optimum k={opt.k:.0f}, b={opt.b:.1f}")
        if data is measured:
            ax.plot([m["measured_k_n_per_m"]], [m["measured_b_ns_per_m"]], marker="s", markersize=22,
                    markerfacecolor="none", markeredgecolor="orange", markeredgewidth=2, linestyle="none",
                    label="measured minimum")
        kk = np.geomspace(ks[0], ks[-1], 50)
        ax.plot(kk, np.sqrt(2 * kk * report.axis_mass_kg), color="cyan", linestyle="--", linewidth=1,
                label="b = sqrt(2 k m) (zeta 0.707)")
        ax.axvline(opt.k, color="cyan", linestyle=":", linewidth=1)
        ax.set_xticks(ks, [f"{k:.0f}" for k in ks])
        ax.set_yticks(bs, [f"{b:.1f}" for b in bs])
        ax.minorticks_off()
        ax.set_xlabel("stiffness k (N/m)")
        ax.set_title(f"cost rate <(F/Ftol)^2 + (X/Xtol)^2>, {title}", fontsize=10)
    axes[0].set_ylabel("damping b (N s/m)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8)
    fig.colorbar(mesh, ax=list(axes), label="cost rate (dimensionless)")
    fig.suptitle(f"radial axis, m = {report.axis_mass_kg:g} kg, Ftol {s.force_tol_n:g} N, Xtol {s.position_tol_m:g} m,"
                 f" S {s.noise_n2s:g} N^2 s, {s.duration_s:g} s per point, seed {s.seed}", fontsize=10)
    return fig


def _edges(values: np.ndarray) -> np.ndarray:
    lv = np.log(values)
    step = lv[1] - lv[0] if len(lv) > 1 else 0.5
    return np.exp(np.concatenate([lv - step / 2, lv[-1:] + step / 2]))


def save_figure(fig: Figure, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=110)
    return path


# --- contact ----------------------------------------------------------------------------------------------


def cmd_contact(args: argparse.Namespace, _: argparse.ArgumentParser) -> int:
    from marble.tools import experiment as ex

    setup = ex.ContactSetup(wall_x_m=args.wall_x, wall_k_n_per_m=args.wall_k, depth_m=args.depth,
                            k_high_n_per_m=args.k, k_low_n_per_m=args.k_low)
    print(f"wall x = {setup.wall_x_m} m (solid beyond, k_w {setup.wall_k_n_per_m:g} N/m); virtual position "
          f"{1000 * setup.depth_m:g} mm into it; k {setup.k_high_n_per_m:g} then {setup.k_low_n_per_m:g} N/m",
          flush=True)
    started = time.monotonic()
    with ex.Loop(args.out / "logs") as loop:
        phases = ex.run_contact(setup, loop)
    ok = print_contact(setup, phases)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "contact.json"
    path.write_text(json.dumps({"setup": asdict(setup), "phases": [asdict(p) for p in phases], "passed": ok,
                                "wall_s": time.monotonic() - started}, indent=2) + "\n")
    print(f"wrote {path}")
    return 0 if ok else 1


def contact_checks(setup: ContactSetup, phases: list[ContactPhase], tol: float = 0.02) -> dict[str, bool]:
    """Steady force = k d k_w/(k + k_w) within ``tol``, no chatter (std < 1 % of the force, always in contact),
    the force kept while sliding, and lower with the lower stiffness."""
    by = {p.name: p for p in phases}
    return {
        "press": abs(by["press"].force_mean_n / by["press"].predicted_n - 1) <= tol,
        "no_chatter": all(p.force_std_n <= 0.01 * p.predicted_n and p.force_min_n > 0 for p in phases),
        "slide": abs(by["slide"].force_min_n / by["press"].force_mean_n - 1) <= 0.05
        and abs(by["slide"].force_max_n / by["press"].force_mean_n - 1) <= 0.05
        and abs(by["hold"].force_mean_n / by["press"].force_mean_n - 1) <= tol,
        "softer": abs(by["soft"].force_mean_n / by["soft"].predicted_n - 1) <= tol
        and by["soft"].force_mean_n < by["hold"].force_mean_n,
    }


def print_contact(setup: ContactSetup, phases: list[ContactPhase]) -> bool:
    for p in phases:
        print(f"  {p.name:5s} k {p.k_n_per_m:6.0f} N/m: force {p.force_mean_n:7.3f} N (std {p.force_std_n:.2g}, "
              f"range {p.force_min_n:.3f}..{p.force_max_n:.3f}); k d k_w/(k+k_w) = {p.predicted_n:.3f} N, "
              f"k d = {p.rigid_n:.3f} N; end-point y {1000 * p.y_m:.1f} mm")
    checks = contact_checks(setup, phases)
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'} {name}")
    return all(checks.values())


# --- registration -----------------------------------------------------------------------------------------


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    exp = sub.add_parser("experiment", help="Part III measured in the running loop: optimal impedance, contact")
    kinds = exp.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    o = kinds.add_parser(
        "optimal", help="sweep k, b around the predicted optimum against white-noise forces (lockstep loop)",
        description="Holds the radial axis (at azimuth 0, elevation 0: end-point mass = the slide mass) with a "
        "spring-damper against a white-noise end-point force, for every (k, b) of a grid log-spaced around "
        "k = Ftol/Xtol, b = sqrt(2 k m), in the real distributed loop (router, plant and axis workers as "
        "processes, lockstep clock, the same noise seed at every point). Writes optimal.csv, optimal.json and "
        "optimal_cost.png; exit code 1 unless the measured minimum is the predicted one (within the grid) and the "
        "variances at the optimum are S/(2bk) and S/(2bm) within 10 %.")
    o.add_argument("--mass", type=float, default=3.0, metavar="KG", help="radial axis mass: the plant's and the "
                   "axis workers' slide mass (default: %(default)s, the arm's)")
    o.add_argument("--force-tol", type=float, default=12.0, metavar="N", help="Ftol (default: %(default)s)")
    o.add_argument("--position-tol", type=float, default=0.01, metavar="M", help="Xtol (default: %(default)s)")
    o.add_argument("--noise", type=float, default=5.0, metavar="S", help="noise strength, N^2 s (default: %(default)s)")
    o.add_argument("--grid", type=int, default=5, metavar="N", help="N x N points (default: %(default)s)")
    o.add_argument("--span", type=float, default=4.0, metavar="F",
                   help="the grid spans /F .. xF around the optimum (default: %(default)s)")
    o.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="simulated seconds of cost measurement per point (default: %(default)s)")
    o.add_argument("--settle", type=float, default=1.0, metavar="S", help="discarded start of every run "
                   "(default: %(default)s)")
    o.add_argument("--var-duration", type=float, default=None, metavar="S", help="simulated seconds at the "
                   "optimum for the variance check (default: what a sound 10 %% test needs, from the correlation time)")
    o.add_argument("--seed", type=int, default=1, help="noise seed, the same at every point (default: %(default)s)")
    o.add_argument("--radius", type=float, default=0.6, metavar="M", help="slide extension r of q0 = (0, 0, r) "
                   "(default: %(default)s)")
    o.add_argument("--out", type=Path, default=Path("out/experiment"), metavar="DIR",
                   help="where the table, the plot and the logs go (default: %(default)s)")
    o.set_defaults(handler=cmd_optimal)
    c = kinds.add_parser("contact", help="press into a wall, slide along it, press softer (lockstep loop)",
                         description="The virtual position DEPTH into a wall x = WALL_X with stiffness K: the steady "
                         "interface force (PlantState.f_contact) must be k d k_w/(k + k_w) within 2 %, without "
                         "chatter, kept while sliding along the wall, and lower with K_LOW.")
    c.add_argument("--wall-x", type=float, default=0.65, metavar="M", help="wall plane x (default: %(default)s)")
    c.add_argument("--wall-k", type=float, default=2e4, metavar="N/M", help="wall stiffness (default: %(default)s)")
    c.add_argument("--depth", type=float, default=0.01, metavar="M", help="virtual position into the wall "
                   "(default: %(default)s)")
    c.add_argument("--k", type=float, default=1000.0, metavar="N/M", help="stiffness (default: %(default)s)")
    c.add_argument("--k-low", type=float, default=250.0, metavar="N/M", help="the lower stiffness "
                   "(default: %(default)s)")
    c.add_argument("--out", type=Path, default=Path("out/experiment"), metavar="DIR",
                   help="where contact.json and the logs go (default: %(default)s)")
    c.set_defaults(handler=cmd_contact)
