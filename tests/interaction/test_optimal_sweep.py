"""The full experiment: `marble experiment optimal` with its defaults (a 5 x 5 grid, ~490 s of simulated time:
about 6 minutes on a quiet 2-core machine, longer on a busy one). Slow: its own CI step (`scripts/test -m slow`)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.integration]

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(3600)
def test_the_measured_cost_is_least_at_the_predicted_optimal_impedance(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "marble", "experiment", "optimal", "--out", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=3500)
    out = proc.stdout + proc.stderr
    doc = json.loads((tmp_path / "optimal.json").read_text())
    assert (tmp_path / "optimal.csv").read_text().count("\n") == 26, "a header and 25 rows"
    assert (tmp_path / "optimal_cost.png").stat().st_size > 20_000, "the cost surface was drawn"
    m, v = doc["checks"]["minimum"], doc["checks"]["variances"]
    assert doc["axis"]["mass_kg"] == 3.0 and doc["axis"]["direction"] == [1.0, 0.0, 0.0], "the radial axis"
    assert m["measured_k_n_per_m"] == pytest.approx(12.0 / 0.01), f"argmin k = Ftol/Xtol:\n{out}"
    assert m["measured_b_ns_per_m"] == pytest.approx(math.sqrt(2 * 1200.0 * 3.0)), f"argmin b = sqrt(2 k m):\n{out}"
    assert v["run_s"] >= 200, "the run at the optimum is long enough for a 10 % test"
    assert abs(v["var_x_over_theory"] - 1) <= 0.10, f"var X = S/(2bk) within 10 %:\n{out}"
    assert abs(v["var_v_over_theory"] - 1) <= 0.10, f"var V = S/(2bm) within 10 %:\n{out}"
    points = {(p["i"], p["j"]): p for p in doc["points"]}
    for p in points.values():
        assert p["twin_error"] < 0.01, f"at k {p['k_n_per_m']}, b {p['b_ns_per_m']} the loop is the ideal system"
    # away from the optimum along k and along b the cost rises (common random numbers make this clean)
    for step in (-2, -1, 1, 2):
        outer = 2 + step
        inner = outer - (1 if step > 0 else -1)  # one cell nearer the centre
        assert points[(outer, 2)]["cost"] > points[(inner, 2)]["cost"], f"cost rises along k at index {outer}"
        assert points[(2, outer)]["cost"] > points[(2, inner)]["cost"], f"cost rises along b at index {outer}"
    assert proc.returncode == 0, f"the experiment reports its checks as passed:\n{out}"
