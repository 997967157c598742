"""Wires followed as curves and the grid checks that judge them: a bent wire keeps its bend, a seed that
runs across two wires is dropped rather than the wires, and a faint junction's gap in the ridge mask does
not refuse a true grid. Oracles: the curves and crossings the tests draw."""

import numpy as np
import pytest

from stimuli.calibration.extract import GridNotFound, _check_crossings, _drop_crossing_curves
from stimuli.calibration.wires import WireCurve, follow_wire


def _vertical(x_at, s_range, support):
    """A vertical curve x = x_at(y) as a cubic through four of its points."""
    ys = np.linspace(*s_range, 4)
    s0 = 0.5 * (s_range[0] + s_range[1])
    return WireCurve(is_horizontal=False, coeffs=np.polyfit(ys - s0, x_at(ys), 3), s0=s0, s_range=s_range,
                     support=support)


def test_a_seed_that_ran_diagonally_across_two_wires_is_dropped_and_the_wires_are_kept():
    wires = [_vertical(lambda y, x0=x0: x0 + 0.05 * y, (0.0, 200.0), 1000.0 - x0) for x0 in (20, 40, 60, 80)]
    # from between wires 20 and 40 at the top to between 60 and 80 at the bottom, across 40 and 60, with
    # more support than either of them
    diagonal = _vertical(lambda y: 35 + 0.25 * y, (0.0, 200.0), 995.0)
    kept = _drop_crossing_curves([wires[0], diagonal, *wires[1:]])
    assert [id(c) for c in kept] == [id(c) for c in wires]


def test_a_short_curve_of_a_faint_wire_is_not_judged_where_it_is_extrapolated():
    a = _vertical(lambda y: 20 + 0.05 * y, (0.0, 200.0), 900.0)
    # supported only over y in [150, 200], 10 px right of a; its cubic bends back across a above y = 60
    short = WireCurve(is_horizontal=False, coeffs=np.array([0.0, -0.004, 0.0, 37.5]), s0=175.0,
                      s_range=(150.0, 200.0), support=100.0)
    assert short.position(50.0) < a.position(50.0)  # the extrapolation crosses a ...
    kept = _drop_crossing_curves([a, short])  # ... where short has no ridge: both kept
    assert [id(c) for c in kept] == [id(a), id(short)]


def test_a_bent_wire_whose_straight_fit_is_already_stable_still_gets_its_bend():
    # ridge pixels of a vertical wire bowing 2 px over 200 px: all of them lie within the 2.5 px band of
    # the straight line through it, so the straight fit's pixel choice does not change
    ys = np.arange(0.0, 201.0)
    xs = 100.0 + 2.0 * (1 - ((ys - 100) / 100) ** 2)
    xr = np.round(xs)
    strength = np.ones_like(ys)
    # the seed: the straight line x = 101.33 (cos 0, sin 0: x cos t + y sin t = rho, t = 0)
    from stimuli.calibration.extract import Line

    curve = follow_wire(Line(rho=101.33, theta=0.0, votes=200), xr, ys, strength)
    assert curve is not None and len(curve.coeffs) == 4
    err = np.abs(curve.position(ys) - xs)
    # measured 0.11 px at worst (the pixels are rounded to whole columns); the straight line is 1.36 px off
    # at the ends
    assert err.max() < 0.35
    line = np.polyval(np.polyfit(ys, xr, 1), ys)
    assert np.abs(line - xs).max() > 1.0


def _grid_ridge(rows, cols, spacing, origin, shape=(200, 240), holes=()):
    """A ridge image of a rows x cols grid of 1 px lines (value 100), with the ridge removed in a 7 x 7
    square around each crossing (i, j) in ``holes``; and the crossings (x, y)."""
    ridge = np.zeros(shape, np.float32)
    x0, y0 = origin
    for i in range(rows):
        ridge[y0 + i * spacing, x0:x0 + (cols - 1) * spacing + 1] = 100
    for j in range(cols):
        ridge[y0:y0 + (rows - 1) * spacing + 1, x0 + j * spacing] = 100
    for i, j in holes:
        y, x = y0 + i * spacing, x0 + j * spacing
        ridge[y - 3:y + 4, x - 3:x + 4] = 0
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    pts = np.stack([x0 + jj * spacing, y0 + ii * spacing], axis=-1).astype(float)
    return ridge, pts


def test_one_crossing_in_a_faint_junctions_gap_of_the_ridge_does_not_refuse_the_grid():
    ridge, pts = _grid_ridge(6, 8, 20, (30, 30), holes=[(3, 4)])
    _check_crossings(pts, ridge, threshold=10.0)  # 1 of 48 off the mask: allowed
    ridge, pts = _grid_ridge(6, 8, 20, (30, 30), holes=[(3, 4), (1, 1), (5, 6)])
    with pytest.raises(GridNotFound, match="3 of 48 grid crossings are not on a wire"):
        _check_crossings(pts, ridge, threshold=10.0)  # more than one in 20


def test_a_grid_half_a_spacing_off_the_wires_is_still_refused():
    ridge, pts = _grid_ridge(6, 8, 20, (30, 30))
    with pytest.raises(GridNotFound, match="48 of 48 grid crossings are not on a wire"):
        _check_crossings(pts + 10.0, ridge, threshold=10.0)


def test_the_written_out_fits_and_angles_equal_numpys_bit_for_bit():
    # the wire follower's polyfit, np.polyder's product and the crossing angle written out for speed
    # (issue 29): the same numbers as NumPy's own functions on random weighted data and curves
    from stimuli.calibration.wires import _polyfit, crossing_angle_deg

    rng = np.random.default_rng(3)
    for deg in (1, 2, 3):
        x = rng.uniform(-80, 80, 300)
        y = 0.001 * x ** 2 + rng.normal(0, 0.5, 300)
        w = np.sqrt(rng.uniform(0.1, 9.0, 300))
        assert np.array_equal(_polyfit(x, y, deg, w), np.polyfit(x, y, deg, w=w))
    for _ in range(200):
        h = WireCurve(True, rng.normal(0, [1e-6, 1e-3, 0.3, 100]), float(rng.uniform(0, 600)), (0.0, 1.0), 1.0)
        v = WireCurve(False, rng.normal(0, [1e-6, 1e-3, 0.3, 100]), float(rng.uniform(0, 400)), (0.0, 1.0), 1.0)
        pt = rng.uniform(0, 500, 2)
        a, b = np.array([1.0, float(h.slope(pt[0]))]), np.array([float(v.slope(pt[1])), 1.0])
        ref = np.degrees(np.arccos(min(1.0, abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)))))
        assert crossing_angle_deg(h, v, pt) == pytest.approx(ref, abs=1e-12)
