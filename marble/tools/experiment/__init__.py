"""Part III in the running loop: the optimal impedance and contact, measured in the Exudyn plant.

**Optimal impedance** (``marble experiment optimal``). One axis of the arm, mass ``m``, is held by a commanded
spring-damper ``k, b`` against a white-noise end-point force of strength ``S`` (``E[F(t)F(t+s)] = S delta(s)``).
The axis is the radial one at ``q0 = (0, 0, R)`` (azimuth 0, elevation 0): there the end-point inertia is
diagonal, its radial eigen-axis is world ``x`` and its eigen-mass is the slide mass, which the plant and the axis
workers take from ``--slide-mass`` so that ``m`` is whatever the experiment asks for. Over each run we measure
the radial deviation ``X``, velocity ``V``, the interface force ``F = k X + b V`` and the cost rate
``J = <(F/Ftol)^2 + (X/Xtol)^2>``. Theory (:mod:`marble.core.impedance`): ``E[X^2] = S/(2bk)``,
``E[V^2] = S/(2bm)``, ``J`` is least at ``k = Ftol/Xtol``, ``b = sqrt(2 k m)``.

* A grid of ``(k, b)`` log-spaced around the predicted optimum; every point is a fresh plant run with the
  **same noise seed** (common random numbers: the noise is the same sequence at every point, so the cost
  *differences* that decide the argmin are far less noisy than the costs themselves). Every point measures the
  cost over the same window (``settle .. settle + duration``).
* Statistics of a variance estimate: for a stationary Gaussian process sampled over ``T`` the relative
  standard error of the sample variance is ``sqrt(4 I / T)``, ``I = int_0^inf rho(s)^2 ds`` (``rho`` the
  autocorrelation; :func:`correlation_integrals`, exact from the Lyapunov solution). At the optimum
  (``zeta = 1/sqrt(2)``) ``I_x = 3/(4 zeta w)``, ``I_v = 1/(4 zeta w)``. The run at the predicted optimum is as
  long as a sound 10 % test needs: ``3 sigma + |sampled-loop bias| <= 10 %`` (:func:`needed_duration`; the
  bias is the exact difference between the 1 kHz sampled loop and the continuous formula,
  :func:`sampled_covariance`).
  Other points report their variances with their own standard error (their runs are too short for a 10 %
  test: an overdamped corner's correlation time is seconds).
* The realisation, at every point: ``X(t)`` is compared sample by sample with the response of the ideal 1 kHz
  sampled mass-spring-damper to the *recorded* disturbance (:func:`twin_error`). This has no sampling error:
  it shows that the loop is that system, so what separates a measured variance from ``S/(2bk)`` is the
  finite run, whose size the standard error states.

**Contact** (``marble experiment contact``, :func:`run_contact`): a wall ``x = wall_x`` (solid beyond), the
virtual position 1 cm into it with stiffness ``k``; the steady interface force is that of two springs in
series, ``k d k_w / (k + k_w)`` (``-> k d`` for a rigid wall), it stays while the virtual position slides along
the wall, and it falls with ``k`` (an unyielding environment has a low admittance: ``Z = p Y`` is small).

The loop harness (:class:`Loop`) starts the router and three axis workers as processes on a free port, and a
plant per run (lockstep clock: repeatable and as fast as the machine allows); this process joins the bus,
publishes the impedance commands (re-sent within their time-to-live) and records ``marble/<robot>/state`` at
the full rate.
"""

from __future__ import annotations

from marble.tools.experiment.contact import ContactPhase, ContactSetup, run_contact
from marble.tools.experiment.harness import Loop, StateRecorder, Trace, free_port, spring_damper
from marble.tools.experiment.optimal import (
    OptimalReport,
    OptimalSetup,
    PointResult,
    analyse_point,
    estimated_sim_s,
    iter_rows,
    judge,
    run_optimal,
    run_point,
    twin_error,
)
from marble.tools.experiment.stats import (
    correlation_integrals,
    grid_axis,
    linear_response,
    loop_bias,
    nearest_cells,
    needed_duration,
    sampled_covariance,
    variance_rel_std,
)

__all__ = [
    "ContactPhase", "ContactSetup", "Loop", "OptimalReport", "OptimalSetup", "PointResult", "StateRecorder",
    "Trace", "analyse_point", "correlation_integrals", "estimated_sim_s", "free_port", "grid_axis", "iter_rows",
    "judge", "linear_response", "loop_bias", "nearest_cells", "needed_duration", "run_contact", "run_optimal",
    "run_point", "sampled_covariance", "spring_damper", "twin_error", "variance_rel_std",
]
