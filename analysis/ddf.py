"""Denominator degrees of freedom for linear mixed models: Satterthwaite and Kenward-Roger.

Pure numpy functions on the pieces of a fitted REML model, used by
:mod:`analysis.mixed`. Notation (all for the variance parameters
``sigma2 = (sigma2_1, ..., sigma2_r)`` with ``V = sum_k sigma2_k G_k``):

``phi``
    ``(p, p)`` covariance of the fixed effects, ``(X' V^-1 X)^-1``.
``jac``
    ``(r, p, p)``: ``d phi / d sigma2_k = -phi P_k phi``.
``p_mats``
    ``(r, p, p)``: ``P_k = -X' V^-1 G_k V^-1 X`` (pbkrtest's ``P``).
``vcov_varpar``
    ``(r, r)`` asymptotic covariance of the variance parameters.

Satterthwaite (as lmerTest 3.1 ``contest1D`` / ``contestMD``)
    For one contrast ``l``: ``nu = 2 (l' phi l)^2 / (g' A g)`` with
    ``g_k = l' jac_k l`` and ``A = 2 H^-1``, ``H`` the observed Hessian of the
    REML deviance (-2 log restricted likelihood) at the optimum. lmerTest takes
    ``H`` numerically in its ``(theta, sigma)`` parameterisation; at a
    stationary point the quadratic form ``g' H^-1 g`` is the same in any
    parameterisation (the Jacobians cancel), so the variance parameterisation
    with the analytic Hessian gives the same number without finite differences.
    For a q-row contrast ``L`` (q > 1): eigen-decompose ``L phi L' = U D U'``,
    take the Satterthwaite ``nu_m`` of each rotated row ``u_m' L``, and
    ``F = sum_m t_m^2 / q`` on ``q`` and ``2E / (E - q)`` df with
    ``E = sum_m nu_m / (nu_m - 2)`` (2 if any ``nu_m <= 2``); the mean of the
    ``nu_m`` when they are all equal (lmerTest's ``get_Fstat_ddf``).

Kenward-Roger (Kenward & Roger 1997, as pbkrtest 0.5 ``vcovAdj`` / ``KRmodcomp``)
    ``W = 2 IE^-1`` with the expected REML information
    ``IE_kl = tr(V^-1 G_k V^-1 G_l) - 2 tr(phi Q_kl) + tr(phi P_k phi P_l)``,
    ``Q_kl = X' V^-1 G_k V^-1 G_l V^-1 X``;
    ``phi_A = phi + 2 phi U phi``, ``U = sum_kl W_kl (Q_kl - P_k phi P_l)``
    (the second-derivative term ``R_kl`` vanishes: ``V`` is linear in ``sigma2``).
    For ``L`` of rank q: ``Theta = L' (L phi L')^-1 L``,
    ``A1 = sum_kl W_kl tr(Theta phi P_k phi) tr(Theta phi P_l phi)``,
    ``A2 = sum_kl W_kl tr(Theta phi P_k phi Theta phi P_l phi)``, then
    ``B, g, c1, c2, c3, rho`` as in pbkrtest, ``m = 4 + (q + 2) / (q rho - 1)``,
    ``lambda = m (1 - A2 / q) / (m - 2)`` (1 when ``|m - 2| < 0.01``), and
    ``F = lambda / q (L b)' (L phi_A L')^-1 (L b)`` on ``q`` and ``m`` df.
    For one contrast ``lambda = 1`` exactly, so t tests use ``phi_A`` and ``m``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "DDF_METHODS",
    "satterthwaite_df",
    "satterthwaite_ftest",
    "fstat_ddf",
    "kenward_roger_vcov",
    "kenward_roger_ftest",
]

#: The denominator-df methods, as the ``ddf=`` arguments and ``wisar analyze --ddf`` name them.
DDF_METHODS = ("satterthwaite", "kenward-roger")


def satterthwaite_df(l_vec, *, phi, jac, vcov_varpar):
    """Satterthwaite degrees of freedom of one contrast ``l' beta``.

    Parameters
    ----------
    l_vec : ndarray, shape (p,)
        Contrast coefficients.
    phi : ndarray, shape (p, p)
        Covariance of the fixed-effect estimates.
    jac : ndarray, shape (r, p, p)
        Derivatives of ``phi`` with respect to the r variance parameters.
    vcov_varpar : ndarray, shape (r, r)
        Asymptotic covariance of the variance parameters (``2 H^-1``).

    Returns
    -------
    float
        ``2 (l' phi l)^2 / (g' A g)``; ``inf`` if the variance of the contrast
        does not depend on the variance parameters.
    """
    l_vec = np.asarray(l_vec, dtype=float)
    var = float(l_vec @ phi @ l_vec)
    grad = np.einsum("i,kij,j->k", l_vec, jac, l_vec)
    denom = float(grad @ vcov_varpar @ grad)
    if denom <= 0.0:
        return float("inf")
    return 2.0 * var * var / denom


def fstat_ddf(nu, *, tol=1e-8):
    """Denominator df of a multi-df F from the df of its rotated t statistics.

    Parameters
    ----------
    nu : sequence of float, length q
        Satterthwaite df of the q orthogonalised contrasts.
    tol : float
        If all ``nu`` agree within ``tol``, their mean is returned.

    Returns
    -------
    float
        ``2 E / (E - q)`` with ``E = sum nu / (nu - 2)``; 2 if any ``nu <= 2``.
    """
    nu = np.asarray(nu, dtype=float)
    if nu.size == 1:
        return float(nu[0])
    if np.all(np.abs(np.diff(nu)) < tol):
        return float(nu.mean())
    if np.any(nu <= 2):
        return 2.0
    e_sum = float(np.sum(nu / (nu - 2.0)))
    return 2.0 * e_sum / (e_sum - nu.size)


def satterthwaite_ftest(l_mat, beta, *, phi, jac, vcov_varpar, eps=np.sqrt(np.finfo(float).eps)):
    """F test of ``L beta = 0`` with Satterthwaite denominator df (lmerTest's ``contestMD``).

    Parameters
    ----------
    l_mat : ndarray, shape (q, p)
        Contrast matrix.
    beta : ndarray, shape (p,)
        Fixed-effect estimates.
    phi, jac, vcov_varpar
        As in :func:`satterthwaite_df`.
    eps : float
        Eigenvalues of ``L phi L'`` below ``eps`` times the largest are dropped.

    Returns
    -------
    (num_df, den_df, F) : (int, float, float)
    """
    l_mat = np.atleast_2d(np.asarray(l_mat, dtype=float))
    vl = l_mat @ phi @ l_mat.T
    evals, evecs = np.linalg.eigh(vl)
    order = np.argsort(evals)[::-1]
    evals, evecs = evals[order], evecs[:, order]
    keep = evals > max(eps * evals[0], 0.0)
    q = int(keep.sum())
    rotated = evecs[:, keep].T @ l_mat
    t2 = (rotated @ beta) ** 2 / evals[keep]
    nu = [satterthwaite_df(row, phi=phi, jac=jac, vcov_varpar=vcov_varpar) for row in rotated]
    return q, fstat_ddf(nu), float(t2.sum() / q)


def kenward_roger_vcov(*, phi, p_mats, q_mats, ktrace):
    """Kenward-Roger adjusted covariance of the fixed effects (pbkrtest's ``vcovAdj``).

    Parameters
    ----------
    phi : ndarray, shape (p, p)
        ``(X' V^-1 X)^-1``.
    p_mats : ndarray, shape (r, p, p)
        ``P_k = -X' V^-1 G_k V^-1 X``.
    q_mats : ndarray, shape (r, r, p, p)
        ``Q_kl = X' V^-1 G_k V^-1 G_l V^-1 X``.
    ktrace : ndarray, shape (r, r)
        ``tr(V^-1 G_k V^-1 G_l)``.

    Returns
    -------
    phi_a : ndarray, shape (p, p)
        Adjusted covariance ``phi + 2 phi U phi``.
    w_mat : ndarray, shape (r, r)
        ``W = 2 IE^-1``, the covariance of the variance parameters from the
        expected information (needed by :func:`kenward_roger_ftest`).
    """
    r = p_mats.shape[0]
    phi_p = np.einsum("ij,kjl->kil", phi, p_mats)  # phi P_k
    ie = np.empty((r, r))
    for k in range(r):
        for l in range(r):
            ie[k, l] = (ktrace[k, l] - 2.0 * np.sum(phi * q_mats[k, l].T)
                        + np.sum(phi_p[k] * phi_p[l].T))
    evals = np.linalg.eigvalsh(0.5 * (ie + ie.T))
    w_mat = 2.0 * (np.linalg.inv(ie) if np.min(np.abs(evals)) > 1e-10 else np.linalg.pinv(ie))
    u_mat = np.zeros_like(phi)
    for k in range(r):
        for l in range(r):
            u_mat += w_mat[k, l] * (q_mats[k, l] - p_mats[k] @ phi @ p_mats[l])
    phi_a = phi + 2.0 * phi @ u_mat @ phi
    return 0.5 * (phi_a + phi_a.T), w_mat


def kenward_roger_ftest(l_mat, beta, *, phi, phi_a, p_mats, w_mat):
    """Kenward-Roger F test of ``L beta = 0`` (pbkrtest's ``KRmodcomp`` with a matrix).

    Parameters
    ----------
    l_mat : ndarray, shape (q, p)
        Contrast matrix of full row rank.
    beta : ndarray, shape (p,)
        Fixed-effect estimates.
    phi, phi_a : ndarray, shape (p, p)
        Unadjusted and adjusted covariance of ``beta``.
    p_mats : ndarray, shape (r, p, p)
        As in :func:`kenward_roger_vcov`.
    w_mat : ndarray, shape (r, r)
        From :func:`kenward_roger_vcov`.

    Returns
    -------
    (num_df, den_df, F, scale) : (int, float, float, float)
        ``F`` is already multiplied by ``scale`` (lambda).
    """
    l_mat = np.atleast_2d(np.asarray(l_mat, dtype=float))
    q = int(np.linalg.matrix_rank(l_mat))
    theta = l_mat.T @ np.linalg.solve(l_mat @ phi @ l_mat.T, l_mat)
    u = [theta @ phi @ pk @ phi for pk in p_mats]
    r = len(u)
    a1 = a2 = 0.0
    for k in range(r):
        for l in range(r):
            a1 += w_mat[k, l] * np.trace(u[k]) * np.trace(u[l])
            a2 += w_mat[k, l] * np.sum(u[k] * u[l].T)
    b = (a1 + 6.0 * a2) / (2.0 * q)
    g = ((q + 1) * a1 - (q + 4) * a2) / ((q + 2) * a2)
    denom = 3.0 * q + 2.0 * (1.0 - g)
    c1, c2, c3 = g / denom, (q - g) / denom, (q + 2 - g) / denom
    v0 = 1.0 + c1 * b
    v0 = 0.0 if abs(v0) < 1e-10 else v0
    v1 = 1.0 - c2 * b
    v2 = 1.0 - c3 * b
    ratio = (1.0 - a2 / q) / v1 if v1 != 0 else 0.0  # pbkrtest's .divZero
    rho = ratio * ratio * v0 / v2 / q
    ddf = 4.0 + (q + 2.0) / (q * rho - 1.0)
    scale = 1.0 if abs(ddf - 2.0) < 0.01 else ddf * (1.0 - a2 / q) / (ddf - 2.0)
    lb = l_mat @ beta
    wald = float(lb @ np.linalg.solve(l_mat @ phi_a @ l_mat.T, lb))
    return q, float(ddf), scale * wald / q, float(scale)
