"""Contact in the real loop: the virtual position 1 cm into a stiff wall gives the spring's force, steadily,
kept while sliding along the wall, and smaller with a smaller stiffness (Z = p Y: an unyielding environment)."""

import pytest

from marble.tools.experiment import ContactSetup, run_contact
from marble.tools.experiment.command import contact_checks

pytestmark = pytest.mark.integration


def test_pressing_into_a_wall_gives_the_series_spring_force_without_chatter(start_loop):
    setup = ContactSetup()  # wall x = 0.65 m, k_w 2e4 N/m, 1 cm in, k 1000 then 250 N/m
    phases = {p.name: p for p in run_contact(setup, start_loop())}
    press, slide, hold, soft = phases["press"], phases["slide"], phases["hold"], phases["soft"]

    # two springs in series: F = k d k_w / (k + k_w) = 9.52 N (k d = 10 N for a rigid wall)
    assert press.force_mean_n == pytest.approx(setup.series_force(1000.0), rel=0.01), (
        f"steady force {press.force_mean_n:.3f} N, springs in series give {setup.series_force(1000.0):.3f} N")
    assert press.force_mean_n == pytest.approx(press.rigid_n, rel=0.06), "within a few percent of k d"
    for p in phases.values():
        assert p.force_min_n > 0, f"{p.name}: the end-point never leaves the wall (no bouncing)"
        assert p.force_std_n < 0.01 * p.predicted_n, f"{p.name}: no chatter, std {p.force_std_n:.3g} N"
    assert slide.y_m > 0.04 and hold.y_m == pytest.approx(setup.slide_m, abs=2e-3), "it moved along the wall"
    assert slide.force_min_n > 0.97 * press.force_mean_n and slide.force_max_n < 1.03 * press.force_mean_n, (
        f"sliding keeps the force: {slide.force_min_n:.3f}..{slide.force_max_n:.3f} N")
    assert hold.force_mean_n == pytest.approx(press.force_mean_n, rel=0.01), "the same force further along"
    assert soft.force_mean_n == pytest.approx(setup.series_force(250.0), rel=0.01), (
        "a quarter of the stiffness: about a quarter of the force")
    assert soft.force_mean_n < 0.3 * hold.force_mean_n
    assert all(contact_checks(setup, list(phases.values())).values()), "the CLI's checks agree"
