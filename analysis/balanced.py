"""Closed-form Type III F tests of within-subject terms for a balanced, complete design.

For ``dv ~ fixed + (1 | subject)`` fitted by REML (:func:`analysis.mixed.fit_mixed`)
the F test of a term can be written in closed form when the design is
*subject-balanced*: every subject has the same number of rows ``m`` and the
same mean of every fixed-effect column (so the only between-subject fixed
effect is the intercept). The study's design is one: each run sees every
video once, every position once and each display x task combination twice.
Then, with ``W`` the fixed-effect columns other than the intercept,
``Wc = W - subject mean`` (= ``W - overall mean``) and ``yc = y - subject mean``:

- the REML (= GLS) estimates of the non-intercept coefficients are the
  within-subject least-squares ones, ``b = (Wc' Wc)^-1 Wc' yc``, whatever the
  variances;
- the REML criterion splits into a within stratum (``SS_W = |yc - Wc b|^2`` on
  ``df_W = N - n_subjects - (p - 1)`` df, expectation ``sigma2``) and a
  between stratum (``SS_B = m sum_i (ybar_i - ybar)^2`` on ``n_subjects - 1``
  df, expectation ``sigma2 + m sigma2_subject``), so ``sigma2 = SS_W / df_W``
  when ``MS_B > MS_W``; otherwise the fit is at the boundary
  (``sigma2_subject = 0``) and ``sigma2 = (SS_W + SS_B) / (N - p)``;
- ``Var(L b) = sigma2 L (Wc' Wc)^-1 L'`` for a contrast ``L`` of the
  non-intercept coefficients, and its Satterthwaite df is the df of the
  ``sigma2`` it uses (``df_W`` inside, ``N - p`` at the boundary, where the
  analysis, as lmerTest at ``theta = 0``, leaves the subject variance out).

So ``F = (L b)' (L (Wc'Wc)^-1 L')^-1 (L b) / (q sigma2)`` on ``q`` and that df,
the same F and p as the REML fit (tests/test_balanced.py checks it to 1e-8,
interior and boundary). The matrices depend only on the design, so
``wisar power`` builds a :class:`BalancedTests` once per study size and tests
every simulated study (and every response, as columns of one array) with a
few matrix products instead of a REML fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis.mixed import _type3_contrasts, model_design, parse_fixed

__all__ = ["BalancedTests", "balanced_tests"]


@dataclass(frozen=True)
class BalancedTests:
    """Precomputed closed-form F tests for one subject-balanced design (see the module docstring).

    Attributes
    ----------
    groups : ndarray, shape (N,)
        Subject index 0..n_subjects-1 of each row, in the order of the data
        the design was built from (responses passed to :meth:`ftest` must be
        in that order).
    n_subjects, rows_per_subject : int
    wc : ndarray, shape (N, p - 1)
        Within-subject centred fixed-effect columns (intercept dropped).
    solve : ndarray, shape (p - 1, N)
        ``(Wc' Wc)^-1 Wc'``.
    contrasts : dict of str -> ndarray, shape (q, p - 1)
        Type III contrast rows of each term on the non-intercept coefficients.
    middle : dict of str -> ndarray, shape (q, q)
        ``(L (Wc' Wc)^-1 L')^-1`` per term.
    df_within, df_pooled : int
        ``N - n_subjects - (p - 1)`` and ``N - p``.
    """

    groups: np.ndarray
    n_subjects: int
    rows_per_subject: int
    wc: np.ndarray
    solve: np.ndarray
    contrasts: dict
    middle: dict
    df_within: int
    df_pooled: int

    def ftest(self, y, term="display"):
        """Type III F test of ``term`` for one or more responses.

        Parameters
        ----------
        y : array_like, shape (N,) or (N, k)
            Response(s), rows in the design's order; no missing values.
        term : str
            A term of the fixed part, e.g. ``"display"`` or ``"display:task"``.

        Returns
        -------
        dict of str -> ndarray, shape (k,) (or scalars for 1-D ``y``)
            ``F, num_df, den_df, p`` and ``boundary`` (True where the subject
            variance is estimated as 0).
        """
        if term not in self.contrasts:
            raise ValueError(f"term: expected one of {sorted(self.contrasts)}, got {term!r}")
        y = np.asarray(y, dtype=float)
        one = y.ndim == 1
        y2 = y[:, None] if one else y
        if y2.shape[0] != self.groups.shape[0]:
            raise ValueError(f"y: expected {self.groups.shape[0]} rows (the design's), got {y2.shape[0]}")
        m = self.rows_per_subject
        sums = np.zeros((self.n_subjects, y2.shape[1]))
        np.add.at(sums, self.groups, y2)
        means = sums / m
        yc = y2 - means[self.groups]
        b = self.solve @ yc  # (p-1, k)
        ss_w = np.einsum("nk,nk->k", yc, yc) - np.einsum("jk,jk->k", b, self.wc.T @ yc)
        ss_w = np.maximum(ss_w, 0.0)
        ss_b = m * np.sum((means - means.mean(axis=0)) ** 2, axis=0)
        ms_w = ss_w / self.df_within
        ms_b = ss_b / (self.n_subjects - 1)
        boundary = ~(ms_b > ms_w)
        sigma2 = np.where(boundary, (ss_w + ss_b) / self.df_pooled, ms_w)
        den = np.where(boundary, float(self.df_pooled), float(self.df_within))
        lb = self.contrasts[term] @ b  # (q, k)
        q = lb.shape[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.einsum("ik,ij,jk->k", lb, self.middle[term], lb) / (q * sigma2)
        from scipy import stats  # imported here: about 1 s at import time, for every `wisar` command

        p = stats.f.sf(f, q, den)
        out = {"F": f, "num_df": np.full(f.shape, q), "den_df": den, "p": p, "boundary": boundary}
        return {k: v[0] for k, v in out.items()} if one else out


def balanced_tests(data, fixed, subject, *, factors=None, tol=1e-9):
    """:class:`BalancedTests` for the design of ``data``, or None if it is not subject-balanced.

    Parameters
    ----------
    data : pandas.DataFrame
        Rows of the design (the response values are not used; rows with a
        missing model variable make the design unusable: None).
    fixed, subject, factors
        As for :func:`analysis.mixed.fit_mixed`.
    tol : float
        Largest allowed spread of a fixed-effect column's subject means.

    Returns
    -------
    BalancedTests or None
        None when subjects have different numbers of rows, a column's subject
        means differ by more than ``tol`` (a between-subject effect), a term's
        Type III contrast involves the intercept, or there are no within df.
    """
    used = [subject] + list(dict.fromkeys(v for t in parse_fixed(fixed) for v in t))
    if data[used].isna().any().any():
        return None
    frame = data[used].copy()
    frame["__design_only__"] = np.arange(len(frame), dtype=float)  # any non-constant response
    design, n_dropped = model_design(frame, "__design_only__", fixed, subject, factors=factors)
    if n_dropped:
        return None
    x, g, k = design.x, design.groups, design.n_groups
    counts = np.bincount(g, minlength=k)
    if counts.min() != counts.max():
        return None
    m = int(counts[0])
    sums = np.zeros((k, x.shape[1]))
    np.add.at(sums, g, x)
    means = sums / m
    if np.max(np.abs(means - means[0])) > tol:
        return None
    n, p = x.shape
    df_within = n - k - (p - 1)
    if df_within < 1:
        return None
    wc = x[:, 1:] - means[0, 1:]
    gram_inv = np.linalg.inv(wc.T @ wc)
    contrasts, middle = {}, {}
    for term, l_mat in _type3_contrasts(design).items():
        if np.any(np.abs(l_mat[:, 0]) > 1e-12):
            return None
        lw = l_mat[:, 1:]
        contrasts[term] = lw
        middle[term] = np.linalg.inv(lw @ gram_inv @ lw.T)
    return BalancedTests(groups=g.copy(), n_subjects=int(k), rows_per_subject=m, wc=wc,
                         solve=gram_inv @ wc.T, contrasts=contrasts, middle=middle,
                         df_within=int(df_within), df_pooled=int(n - p))
