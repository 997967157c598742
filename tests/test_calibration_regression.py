"""Eq. 3.1-3.3 weighted regression and the E-M crossing refinement, against closed forms."""

import numpy as np
import pytest

from stimuli.calibration.refine import (fit_line, intersect_lines, refine_crossing, regress_x_on_y,
                                        regress_y_on_x)


def test_regress_y_on_x_equals_numpy_weighted_polyfit():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 20, 200)
    y = 0.3 * x + 4 + rng.normal(0, 0.5, 200)
    w = rng.uniform(0.1, 5, 200)
    beta, eps = regress_y_on_x(x, y, w)
    # polyfit's w multiplies the residual, so weights w on squared residuals are sqrt(w) there
    slope, intercept = np.polyfit(x, y, 1, w=np.sqrt(w))
    assert beta == pytest.approx(slope, rel=1e-10)
    assert eps == pytest.approx(intercept, rel=1e-10)


def test_regress_x_on_y_equals_numpy_weighted_polyfit_of_x_on_y():
    rng = np.random.default_rng(2)
    y = rng.uniform(0, 30, 150)
    x = -0.2 * y + 7 + rng.normal(0, 0.4, 150)
    w = rng.uniform(0.1, 3, 150)
    beta, eps = regress_x_on_y(x, y, w)
    slope, intercept = np.polyfit(y, x, 1, w=np.sqrt(w))
    assert beta == pytest.approx(slope, rel=1e-10)
    assert eps == pytest.approx(intercept, rel=1e-10)


@pytest.mark.parametrize("angle_deg", [0.0, 10.0, 44.0, 46.0, 80.0, 90.0, 135.0, 179.0])
def test_fit_line_recovers_exact_points_at_every_slope_including_vertical(angle_deg):
    a = np.deg2rad(angle_deg)
    t = np.linspace(-5, 5, 41)
    x = 12.0 + t * np.cos(a)
    y = -3.0 + t * np.sin(a)
    line = fit_line(x, y, np.ones_like(x))
    assert np.abs(line[0] * x + line[1] * y - line[2]).max() < 1e-9
    assert np.hypot(line[0], line[1]) == pytest.approx(1.0)


def test_fit_line_uses_the_horizontal_formulation_for_shallow_lines():
    # for a horizontal band of pixels, the x-on-y slope is undefined (all the spread is in x):
    # the fit must still be the exact weighted mean line y = 5
    x = np.repeat(np.arange(10.0), 3)
    y = np.tile([4.0, 5.0, 6.0], 10)
    w = np.tile([1.0, 2.0, 1.0], 10)
    a, b, c = fit_line(x, y, w)
    assert abs(a) < 1e-12 and c / b == pytest.approx(5.0)


def test_intersect_lines_solves_two_known_lines():
    p = intersect_lines(np.array([1.0, 0.0, 3.0]), np.array([0.0, 1.0, -2.0]))
    np.testing.assert_allclose(p, [3.0, -2.0])


def _render_cross(centre, angle_a, angle_b, size=41, sigma=0.8, supersample=8):
    """Two blurred wires crossing at ``centre`` (x, y), area-sampled: an independent image model."""
    s = supersample
    ys, xs = np.mgrid[0:size * s, 0:size * s]
    xs = -0.5 + (xs + 0.5) / s
    ys = -0.5 + (ys + 0.5) / s
    img = np.zeros_like(xs)
    for ang in (angle_a, angle_b):
        n = np.array([-np.sin(ang), np.cos(ang)])
        d = (xs - centre[0]) * n[0] + (ys - centre[1]) * n[1]
        img = np.maximum(img, np.exp(-0.5 * (d / sigma) ** 2))
    return img.reshape(size, s, size, s).mean(axis=(1, 3))


def test_em_refinement_converges_to_a_known_crossing_from_a_poor_start():
    centre = np.array([20.37, 19.71])
    a, b = np.deg2rad(8.0), np.deg2rad(97.0)
    img = _render_cross(centre, a, b) * 100
    start = centre + np.array([1.2, -0.9])
    dir_a = np.array([np.cos(a + 0.05), np.sin(a + 0.05)])
    dir_b = np.array([np.cos(b - 0.05), np.sin(b - 0.05)])
    point, iters, converged = refine_crossing(img, start, dir_a, dir_b, half_window_px=12)
    assert converged and iters > 1
    # a few hundredths of a pixel of bias remain (window on the pixel grid, band truncation)
    assert np.linalg.norm(point - centre) < 0.05
    assert np.linalg.norm(start - centre) > 1.4
