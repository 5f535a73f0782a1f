"""The paper's figures: the PNGs are written and what they draw is checked (superposition, clearance)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from marble.tools.cli import main
from marble.tools.plots import paper as figures


def png_variance(path) -> float:
    with Image.open(path) as im:
        return float(np.asarray(im.convert("L"), dtype=float).var())


def test_fig3_command_writes_a_png_with_content(tmp_path, capsys):
    out = tmp_path / "fig3.png"
    assert main(["figure", "fig3", "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.format == "PNG" and im.width > 800 and im.height > 300, im.size
    assert png_variance(out) > 100.0, "the figure looks blank"


def test_fig3_sum_panel_is_the_sum_of_the_valley_and_hill_panels():
    d = figures.fig3_data()
    np.testing.assert_allclose(d.total, d.valley + d.hill, rtol=1e-12, atol=1e-12,
                               err_msg="one superposed command must be the sum of its parts (Fig. 3c)")
    assert d.hill.max() > 0.9 * 6.0 and d.valley.min() >= 0.0


def test_fig3_hill_is_exactly_zero_beyond_its_range_and_the_valley_bottoms_at_the_target():
    d = figures.fig3_data()
    yy, xx = np.meshgrid(d.x_m, d.y_m)
    dist = np.hypot(yy - d.obstacle[0], xx - d.obstacle[1])
    assert np.all(d.hill[dist >= d.hill_range_m] == 0.0), "the hill reaches beyond its range"
    i, j = np.unravel_index(np.argmin(d.valley), d.valley.shape)
    assert (d.x_m[j], d.y_m[i]) == pytest.approx(d.target, abs=0.01), "the valley's bottom is the target"
    assert np.argmin(d.total) == np.argmin(d.valley) and d.total.min() == d.valley.min(), (
        "a hill that does not reach the target must not move the valley's floor")


def test_fig5_data_samples_every_100_ms_and_measures_clearance_to_the_surface():
    ee_t = np.arange(0.0, 3.0, 0.02)
    ee_x = np.column_stack([np.full_like(ee_t, 0.55), -0.3 + 0.2 * ee_t, np.full_like(ee_t, 0.7)])
    inv_t = np.arange(0.0, 3.0, 1 / 30)
    centres = [np.array([[0.55, 0.0, 0.9 - 0.05 * t]]) for t in inv_t]
    radii = [np.array([0.06]) for _ in inv_t]
    d = figures.fig5_data(ee_t, ee_x, inv_t, centres, radii, start_s=0.5, end_s=2.5)
    assert np.allclose(np.diff(d.t_s), 0.1) and len(d.t_s) == 21
    k = 10  # t = 1.5 s: end-point at y = 0, invader centre 0.725 - 0.7 = 0.125 above it (within 1/60 s)
    assert d.end_point[k] == pytest.approx([0.55, 0.0, 0.7], abs=1e-9)
    assert d.clearance_m[k] == pytest.approx(0.9 - 0.05 * 1.5 - 0.7 - 0.06, abs=0.002)


@pytest.mark.integration
def test_fig5_from_a_recorded_invader_run_keeps_clearance(invader_recording, tmp_path):
    out = tmp_path / "fig5.png"
    assert main(["figure", "fig5", "--from", str(invader_recording.rrd), "--out", str(out)]) == 0
    assert png_variance(out) > 100.0, "the figure looks blank"
    d = figures.fig5_from_rrd(invader_recording.rrd)
    assert len(d.t_s) >= 10 and np.allclose(np.diff(d.t_s), 0.1), "the leg between the first two targets"
    assert d.clearance_m.min() > 0.0, f"the end-point touched the invader: {d.clearance_m.min():.3f} m"
    moved = np.linalg.norm(d.end_point[-1] - d.end_point[0])
    assert moved > 0.1, f"the window should show the arm moving past the invader (moved {moved:.3f} m)"
    assert d.clearance_m.min() < 0.3, "the default window should contain the closest approach"


def test_fig5_without_a_source_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["figure", "fig5", "--out", "x.png"])
    assert exc.value.code == 2 and "--from" in capsys.readouterr().err
