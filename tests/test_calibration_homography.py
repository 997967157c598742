"""Homography decomposition (thesis 3.3) against OpenCV, solution selection, the rotation mean."""

import cv2
import numpy as np
import pytest

from stimuli.calibration.homography import (decompose_homography, normalise_homography, rotation_angle_deg,
                                            rotation_mean, select_solution)


def _random_rtn(rng, *, small=False):
    from scipy.spatial.transform import Rotation  # imported where used, not at collection (scipy.spatial: about 0.5 s)

    if small:  # a mount: a few degrees of rotation, a sideways baseline, the plane facing the cameras
        R = Rotation.from_rotvec(rng.normal(0, 0.04, 3)).as_matrix()
        n = np.array([rng.normal(0, 0.3), rng.normal(0, 0.3), 1.0])
        t = rng.normal(0, [0.03, 0.01, 0.003])
    else:
        R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        n = rng.normal(0, 1, 3)
        n[2] = abs(n[2]) + 0.3
        t = rng.normal(0, 0.5, 3)
    return R, t, n / np.linalg.norm(n)


@pytest.mark.parametrize("seed", range(12))
def test_decomposition_matches_opencv_and_contains_the_truth(seed):
    rng = np.random.default_rng(seed)
    R, t, n = _random_rtn(rng)
    H = (R + np.outer(t, n)) * rng.uniform(0.2, 5) * rng.choice([-1, 1])
    ours = decompose_homography(H)
    assert len(ours) == 4
    for Rs, ts, ns in ours:
        assert np.linalg.det(Rs) == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_allclose(Rs + np.outer(ts, ns), normalise_homography(H), atol=1e-9)
    assert min(np.abs(Rs - R).max() + np.abs(ts - t).max() + np.abs(ns - n).max() for Rs, ts, ns in ours) < 1e-9
    _, Rc, tc, nc = cv2.decomposeHomographyMat(H, np.eye(3))
    assert len(Rc) == 4
    for Rk, tk, nk in zip(Rc, tc, nc):  # every OpenCV solution is one of ours
        assert min(np.abs(Rs - Rk).max() + np.abs(ts - tk.ravel()).max() + np.abs(ns - nk.ravel()).max()
                   for Rs, ts, ns in ours) < 1e-8


@pytest.mark.parametrize("seed", range(12))
def test_selection_by_largest_normal_z_finds_the_mount_rotation(seed):
    rng = np.random.default_rng(100 + seed)
    R, t, n = _random_rtn(rng, small=True)
    Rs, ts, ns = select_solution(decompose_homography(R + np.outer(t, n)))
    assert rotation_angle_deg(Rs @ R.T) < 1e-7
    assert ns[2] > 0


def test_selection_refuses_when_no_normal_faces_the_camera():
    sols = [(np.eye(3), np.zeros(3), np.array([0.0, 0.0, -1.0]))]
    with pytest.raises(ValueError, match="in front"):
        select_solution(sols)


@pytest.mark.parametrize("spread_rad", [0.01, 0.2, 1.0])
def test_rotation_mean_equals_scipy_chordal_mean(spread_rad):
    from scipy.spatial.transform import Rotation  # imported where used, not at collection (scipy.spatial: about 0.5 s)

    rng = np.random.default_rng(7)
    base = Rotation.from_rotvec([0.02, -0.04, 0.01])
    rots = base * Rotation.from_rotvec(rng.normal(0, spread_rad, (15, 3)))
    ours = rotation_mean(rots.as_matrix())
    ref = rots.mean().as_matrix()
    np.testing.assert_allclose(ours, ref, atol=1e-9)
    assert np.linalg.det(ours) == pytest.approx(1.0)


def test_rotation_mean_of_one_rotation_is_itself_and_angle_is_its_angle():
    from scipy.spatial.transform import Rotation  # imported where used, not at collection (scipy.spatial: about 0.5 s)

    R = Rotation.from_rotvec([0.0, 0.0, np.deg2rad(3.0)]).as_matrix()
    np.testing.assert_allclose(rotation_mean([R]), R, atol=1e-12)
    assert rotation_angle_deg(R) == pytest.approx(3.0)
