"""What an axis does with every command it receives, in plain floats, decides exactly as the numpy reference.

The axis validates and compiles each command (~50 a second) while its real-time state callback waits for the
GIL, so this path has no numpy; these tests hold it to the vectorised reference.
"""

import numpy as np
import pytest

from marble.core import fields as F
from marble.core import scalar
from marble.messages import types as T
from marble.messages.convert import to_field, to_point_field
from marble.messages.validate import Envelope, Rejected, check_impedance

RNG = np.random.default_rng(11)
LIMIT = 5000.0


def _mat(a: np.ndarray) -> T.Mat3:
    return tuple(tuple(float(v) for v in row) for row in a)  # type: ignore[return-value]


def _command(n_hills: int, **over: object) -> T.ImpedanceCommand:
    k = np.array([[200.0, 10.0, 0.0], [10.0, 150.0, 5.0], [0.0, 5.0, 90.0]])
    comps: list[T.Component] = [T.Valley(centre=(0.6, 0.1, 0.6), k=300.0, fmax=15.0),
                                T.Wall(normal=(0.0, 0.3, 2.0), offset=0.45, k=2e4),
                                T.Uniform(force=(0.0, 1.0, 5.0)), T.Uniform(force=(0.5, 0.0, -1.0))]
    comps += [T.Hill(centre=tuple(float(v) for v in c), height=5.0, range=0.2)  # type: ignore[misc]
              for c in RNG.uniform([0.3, -0.3, 0.4], [0.8, 0.3, 0.9], (n_hills, 3))]
    base: dict[str, object] = dict(seq=1, stamp_s=0.0, ttl_s=0.2, x0=(0.5, 0.0, 0.7), stiffness=_mat(k),
                                   damping=_mat(np.eye(3) * 20.0), fields=comps)
    base.update(over)
    return T.ImpedanceCommand(**base)  # type: ignore[arg-type]


def _rows(components: tuple) -> list[list[float]]:
    """A PointField's components as rows of floats (a spring is its 9 stiffnesses and its x0)."""
    return [[float(v) for part in c for v in (part if isinstance(part, tuple) else (part,))] for c in components]


@pytest.mark.parametrize("n_hills", [0, 3, 40])
def test_a_command_compiled_without_numpy_is_the_vectorised_field_and_pushes_the_end_point_as_it_does(n_hills):
    cmd = _command(n_hills)
    fast, reference = to_point_field(cmd), scalar.PointField.of(to_field(cmd))
    assert fast.n_components == reference.n_components == 5 + n_hills
    assert (fast.vector is None) == (fast.n_components < scalar.VECTOR_THRESHOLD)
    # the same components, so the energy bound (the potential) agrees as well as the force
    for kind in ("springs", "valleys", "hills", "walls"):
        got, want = _rows(getattr(fast, kind)), _rows(getattr(reference, kind))
        assert len(got) == len(want), kind
        if got:
            np.testing.assert_allclose(got, want, rtol=1e-15, err_msg=kind)
    np.testing.assert_allclose(fast.uniform, reference.uniform, rtol=1e-15, atol=1e-15)
    for x in RNG.uniform([0.2, -0.4, 0.3], [0.9, 0.4, 1.0], (200, 3)):
        np.testing.assert_allclose(scalar.force(fast, tuple(x)), F.force(to_field(cmd), x), rtol=1e-12, atol=1e-10,
                                   err_msg=f"{n_hills} hills at {x}")
        np.testing.assert_allclose(scalar.force(fast, tuple(x)), scalar.force(reference, tuple(x)), rtol=1e-12,
                                   atol=1e-10)


def _random_symmetric(rank: int, scale: float) -> np.ndarray:
    basis, _ = np.linalg.qr(RNG.normal(size=(3, 3)))
    eig = np.zeros(3)
    eig[:rank] = RNG.uniform(-0.3, 1.0, rank) * scale
    return (basis * eig) @ basis.T


def test_the_stiffness_check_refuses_exactly_the_matrices_with_an_eigenvalue_outside_zero_to_the_limit():
    env = Envelope(max_stiffness_n_per_m=LIMIT)
    decided = 0
    for trial in range(3000):
        m = _random_symmetric(rank=trial % 4, scale=float(RNG.choice([1.0, 100.0, 8000.0])))
        m = (m + m.T) / 2
        eig = np.linalg.eigvalsh(m)
        tol = 1e-9 * max(1.0, float(np.abs(m).max()))
        if -1e-6 * LIMIT < eig[0] < 0.0 or abs(eig[-1] - LIMIT) < 1e-6 * LIMIT:
            continue  # within rounding of a boundary: either answer is right
        should_refuse = eig[0] < -tol or eig[-1] > LIMIT
        cmd = _command(0, stiffness=_mat(m), fields=[])
        try:
            check_impedance(cmd, env)
            refused = False
        except Rejected as exc:
            refused = True
            assert "stiffness K" in str(exc)
        assert refused == should_refuse, f"eigenvalues {eig}"
        decided += 1
    assert decided > 2000


def test_a_singular_stiffness_along_one_direction_is_accepted_and_a_slightly_negative_one_is_refused():
    n = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    along = 800.0 * np.outer(n, n)  # eigenvalues 800, 0, 0: rounding puts the zeros either side of 0
    check_impedance(_command(0, stiffness=_mat(along), fields=[]))
    with pytest.raises(Rejected, match=r"positive semi-definite; smallest eigenvalue -0\.01"):
        check_impedance(_command(0, stiffness=_mat(along - 0.01 * np.eye(3)), fields=[]))
    with pytest.raises(Rejected, match="eigenvalue 6000 exceeds the envelope limit 5000"):
        check_impedance(_command(0, stiffness=_mat(6000.0 * np.outer(n, n)), fields=[]),
                        Envelope(max_stiffness_n_per_m=LIMIT))
