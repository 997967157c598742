"""Grid extraction: duplicate merging, the 45-degree rule, the (i, j) order, refusals."""

import warnings

import cv2
import numpy as np
import pytest

from stimuli.calibration.extract import (GridNotFound, Line, crossing_angle_deg, detect_grid, intersect,
                                         merge_duplicates)


def test_near_vertical_line_as_theta_0_and_theta_pi_is_merged_into_one():
    # x cos(t) + y sin(t) = rho: (100, 0.01) and (-100.2, pi - 0.008) are the same line near x = 100
    a = Line(rho=100.0, theta=0.01, votes=90)
    b = Line(rho=-100.2, theta=np.pi - 0.008, votes=80)
    c = Line(rho=130.0, theta=0.0, votes=70)  # a different wire 30 px to the right
    kept = merge_duplicates([a, b, c], span=(50.0, 250.0), min_gap_px=8.0)
    assert kept == [a, c]


def test_lines_crossing_inside_the_span_at_a_small_angle_are_one_wire_only_if_close_everywhere():
    a = Line(rho=100.0, theta=np.deg2rad(90.0), votes=90)  # y = 100
    tilted = Line(rho=100.0 * np.sin(np.deg2rad(93.0)), theta=np.deg2rad(93.0), votes=50)
    # the tilted line is at y = 100 at x = 0 but 5 px away at x = 100: the same wire over x in [0, 100]
    assert merge_duplicates([a, tilted], span=(0.0, 100.0), min_gap_px=8.0) == [a]
    # over x in [0, 300] it drifts 16 px away: a different line
    assert merge_duplicates([a, tilted], span=(0.0, 300.0), min_gap_px=8.0) == [a, tilted]


def test_crossing_angle_and_intersection_of_hough_lines():
    v = Line(rho=-50.0, theta=np.pi - 1e-9, votes=1)   # x = 50 written with theta ~ pi
    h = Line(rho=20.0, theta=np.pi / 2, votes=1)        # y = 20
    assert crossing_angle_deg(v, h) == pytest.approx(90.0, abs=1e-6)
    np.testing.assert_allclose(intersect(v, h), [50.0, 20.0], atol=1e-6)
    assert crossing_angle_deg(Line(0, 0.01, 1), Line(0, np.pi - 0.01, 1)) == pytest.approx(np.degrees(0.02))


def _line_image(segments, size=(480, 360)):
    img = np.full((size[1], size[0]), 60, np.uint8)
    for p, q in segments:
        cv2.line(img, tuple(int(v) for v in p), tuple(int(v) for v in q), 230, 1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (0, 0), 0.6)


def test_axis_aligned_grid_is_found_in_row_and_column_order():
    xs = 80 + 40 * np.arange(9)
    ys = 60 + 40 * np.arange(7)
    segs = [((x, ys[0] - 20), (x, ys[-1] + 20)) for x in xs] + [((xs[0] - 20, y), (xs[-1] + 20, y)) for y in ys]
    det = detect_grid(_line_image(segs), rows=7, cols=9, polarity="bright")
    gx, gy = np.meshgrid(xs, ys)
    np.testing.assert_allclose(det.points[..., 0], gx, atol=0.75)
    np.testing.assert_allclose(det.points[..., 1], gy, atol=0.75)


def test_grid_with_wires_crossing_at_less_than_45_degrees_is_refused():
    # "horizontal" wires at 20 degrees, "vertical" ones at 60 degrees: they cross at 40 degrees
    segs = []
    d20, d60 = np.deg2rad(20), np.deg2rad(60)
    u, v = np.array([np.cos(d20), np.sin(d20)]), np.array([np.cos(d60), np.sin(d60)])
    origin = np.array([110.0, 60.0])
    for i in range(7):
        a = origin + 32 * i * v
        segs.append((a - 20 * u, a + 8 * 32 * u + 20 * u))
    for j in range(9):
        a = origin + 32 * j * u
        segs.append((a - 20 * v, a + 6 * 32 * v + 20 * v))
    img = _line_image(segs, size=(640, 480))
    with pytest.raises(GridNotFound, match="degrees"):
        detect_grid(img, rows=7, cols=9, polarity="bright")


def test_wrong_wire_count_is_refused_with_the_count_found():
    xs = 80 + 40 * np.arange(9)
    ys = 60 + 40 * np.arange(7)
    segs = [((x, ys[0] - 20), (x, ys[-1] + 20)) for x in xs] + [((xs[0] - 20, y), (xs[-1] + 20, y)) for y in ys]
    with pytest.raises(GridNotFound, match="found 7 horizontal and 9 vertical") as info:
        detect_grid(_line_image(segs), rows=6, cols=9, polarity="bright")
    assert info.value.found == (7, 9)


@pytest.mark.slow
def test_image_without_a_rig_is_refused():
    rng = np.random.default_rng(0)
    img = np.clip(rng.normal(120, 3, (240, 320)), 0, 255).astype(np.uint8)
    with pytest.raises(GridNotFound):
        detect_grid(img, rows=7, cols=9)


def test_line_medians_equal_numpys_nanmedian_and_merging_stops_after_the_lines_asked_for():
    # remove_line_offsets' medians and the seeds' merging, made faster for issue 29, against NumPy
    # and against the merging without a limit
    from stimuli.calibration.extract import _line_medians, _merge_duplicate_rows

    rng = np.random.default_rng(4)
    vals = rng.normal(0, 3, (240, 650)).astype(np.float32)
    use = rng.uniform(size=vals.shape) > 0.3
    use[:, 5] = False  # a line without any value
    use[:, 6] = use[:, 6] & (np.arange(240) < 7)  # and one with few
    nan = np.where(use, vals, np.nan)
    for axis in (0, 1):
        counts = use.sum(axis=axis)
        with warnings.catch_warnings():  # the all-NaN column
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = np.nanmedian(nan, axis=axis)
        got = _line_medians(np.where(use, vals, np.inf), counts, axis=axis)
        assert np.array_equal(got[counts > 0], ref[counts > 0])
    rows = np.column_stack([rng.uniform(0, 400, 500), np.full(500, np.pi / 2) + rng.normal(0, 0.01, 500),
                            np.sort(rng.uniform(10, 100, 500))[::-1]])
    full = _merge_duplicate_rows(rows, True, span=(0.0, 300.0), min_gap_px=6.0)
    assert len(full) > 12
    assert _merge_duplicate_rows(rows, True, span=(0.0, 300.0), min_gap_px=6.0, limit=12) == full[:12]
