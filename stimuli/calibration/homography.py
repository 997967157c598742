"""Mount rotation from per-pair homographies (thesis 2.3.1 "Extrinsic Camera Calibration" and 3.3).

For one image pair, with the crossings in K-normalised undistorted coordinates
p' (visible) and q' (IR), the homography p' ~ H q' is that of the rig plane:
H = R + (1/d) T N^T (Eq. 2.3), with R the IR-to-visible rotation, T the
baseline and N the plane normal in IR camera coordinates (N^T X = d for the
rig's points X). ``decompose_homography`` recovers the four (R, T/d, N)
solutions by the SVD construction of Michaelsen (3.3; the Faugeras-Lustman
case of positive depth), ``select_solution`` keeps the physical one (normal
towards the camera: N_z > 0, the largest N_z), and ``rotation_mean`` averages
the per-pair rotations (chordal L2 mean: the rotation nearest, in Frobenius
norm, to the arithmetic mean of the matrices).
"""

from __future__ import annotations

import numpy as np


def normalise_homography(H: np.ndarray) -> np.ndarray:
    """Scale H so that its middle singular value is 1 and det(H) > 0.

    For H = R + t n^T the middle singular value is exactly 1; det(H) = 1 + n^T R^T t
    is positive when both cameras are on the same side of the plane.
    """
    H = np.asarray(H, dtype=np.float64)
    s = np.linalg.svd(H, compute_uv=False)
    H = H / s[1]
    return -H if np.linalg.det(H) < 0 else H


def decompose_homography(H: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The four decompositions H = R + t n^T of a calibrated homography (Eq. 2.3, 3.5-3.6).

    Parameters
    ----------
    H : ndarray, shape (3, 3)
        Homography between K-normalised image coordinates, any scale and sign.

    Returns
    -------
    list of (R, t, n)
        R (3, 3) proper rotation, t (3,) translation divided by the plane distance,
        n (3,) unit plane normal; four solutions (one if H is a pure rotation).
    """
    H = normalise_homography(H)
    U, S, Vt = np.linalg.svd(H)
    V = Vt.T
    if np.linalg.det(U) < 0:  # make U and V rotations without changing U S V^T
        U[:, 2] *= -1
        V[:, 2] *= -1
    d1, d3 = S[0], S[2]  # S[1] == 1 after normalisation
    if d1 - d3 < 1e-12:
        # no translation: H is the rotation itself and the plane is undetermined
        return [(U @ Vt if np.linalg.det(V) > 0 else U @ V.T, np.zeros(3), np.array([0.0, 0.0, 1.0]))]
    if np.linalg.det(V) < 0:
        V = -V
        U = -U  # (-U) S (-V)^T = U S V^T; both now have det +1 (3x3: det(-A) = -det(A))
    a = np.sqrt(max(d1 ** 2 - 1.0, 0.0) / (d1 ** 2 - d3 ** 2))
    b = np.sqrt(max(1.0 - d3 ** 2, 0.0) / (d1 ** 2 - d3 ** 2))
    solutions = []
    for s1 in (1.0, -1.0):
        for s2 in (1.0, -1.0):
            nx, nz = s1 * a, s2 * b
            sin_b = (d1 - d3) * nx * nz
            cos_b = (d1 * d3 + 1.0) / (d1 + d3)
            Rp = np.array([[cos_b, 0.0, -sin_b], [0.0, 1.0, 0.0], [sin_b, 0.0, cos_b]])  # Eq. 3.5
            tp = (d1 - d3) * np.array([nx, 0.0, -nz])
            n_p = np.array([nx, 0.0, nz])                                                  # Eq. 3.6
            solutions.append((U @ Rp @ V.T, U @ tp, V @ n_p))
    return solutions


def select_solution(solutions: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The physical decomposition (thesis 3.3): drop N_z < 0, keep the largest N_z.

    Raises
    ------
    ValueError
        If no solution has a normal facing the camera or the rotation is improper.
    """
    front = [s for s in solutions if s[2][2] > 0]
    if not front:
        raise ValueError("no homography decomposition has the plane in front of the cameras")
    R, t, n = max(front, key=lambda s: s[2][2])
    if not abs(np.linalg.det(R) - 1.0) < 1e-6:
        raise ValueError(f"decomposed rotation has det {np.linalg.det(R):.6f}, expected +1")
    return R, t, n


def rotation_mean(rotations: np.ndarray | list) -> np.ndarray:
    """Chordal L2 mean of rotations: argmin_R sum ||R - R_k||_F^2 over SO(3).

    Parameters
    ----------
    rotations : array-like, shape (K, 3, 3)

    Returns
    -------
    ndarray, shape (3, 3)
        The projection of the arithmetic mean onto SO(3) (SVD with the determinant fixed to +1);
        the same mean as ``scipy.spatial.transform.Rotation.mean``.
    """
    M = np.mean(np.asarray(rotations, dtype=np.float64), axis=0)
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees, in [0, 180]."""
    c = (np.trace(R) - 1.0) / 2.0
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.degrees(np.arctan2(s, c)))  # accurate near 0, unlike arccos alone
