"""The command line: answers, JSON output, and a clear exit code 2 on bad arguments."""

import json
import math
import subprocess
import sys

import pytest

from marble.tools.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    return code, capsys.readouterr()


def test_optimal_impedance_json_has_k_b_zeta(capsys):
    code, out = run(capsys, "impedance", "optimal", "--mass", "3", "--force-tol", "10", "--position-tol", "0.01",
                    "--json")
    data = json.loads(out.out)
    assert code == 0
    assert data["k"] == pytest.approx(1000.0) and data["b"] == pytest.approx(math.sqrt(6000.0))
    assert data["zeta"] == pytest.approx(0.7071, abs=1e-4)


def test_velocity_tolerance_raises_the_damping_ratio(capsys):
    _, out = run(capsys, "impedance", "optimal", "--mass", "3", "--force-tol", "10", "--position-tol", "0.01",
                 "--velocity-tol", "0.05", "--json")
    assert json.loads(out.out)["zeta"] > 0.75


def test_static_rules_print_z(capsys):
    _, out = run(capsys, "impedance", "static", "--admittance", "0.02", "--weight", "400", "--task", "manipulate",
                 "--json")
    assert json.loads(out.out)["z"] == pytest.approx(8.0), "Z = p Y"
    _, out = run(capsys, "impedance", "static", "--admittance", "0.02", "--task", "transport", "--json")
    assert json.loads(out.out)["z"] == pytest.approx(50.0), "Z = 1/Y"


@pytest.mark.parametrize("argv,needle", [
    (["impedance", "optimal", "--mass", "-1", "--force-tol", "1", "--position-tol", "1"], "--mass"),
    (["impedance", "optimal", "--mass", "1", "--force-tol", "nan", "--position-tol", "1"], "--force-tol"),
    (["impedance", "optimal", "--mass", "1", "--force-tol", "1"], "--position-tol"),
    (["impedance", "static", "--admittance", "1", "--task", "manipulate"], "--weight"),
    (["impedance", "static", "--admittance", "1", "--task", "juggle"], "juggle"),
])
def test_bad_arguments_exit_2_with_a_message_naming_the_problem(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "marble.tools.cli", *argv], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc
    assert needle in proc.stderr, proc.stderr
