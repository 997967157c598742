"""Mixed-model ANOVA with LS means, as lme4 + lmerTest + emmeans + pbkrtest (and SAS PROC MIXED) give.

The model (thesis 2.4 and 3.5: "mixed models ANOVA with subjects as a random
blocking factor; all other variables fixed effects; results as Least Squares
Means") is, per response,

    dv ~ <fixed> + (1 | subject)        e.g.  dv ~ display * task + video + position + (1 | run)

fitted by REML:  y = X beta + Z b + e,  b ~ N(0, sigma2_subject I),
e ~ N(0, sigma2_residual I),  V = sigma2_subject Z Z' + sigma2_residual I.

Fixed part
    ``fixed`` is a formula right-hand side: terms joined by ``+``; ``a:b`` is an
    interaction; ``a * b`` expands to ``a + b + a:b`` (R semantics). Terms are
    ordered like R: main effects, then two-way interactions, ... Every
    interaction must have its lower-order terms in the model (use ``*``).
    Factors are coded with sum-to-zero contrasts (R's ``contr.sum``: the
    column for level j is +1 at level j, -1 at the last level), numeric
    covariates enter as they are. Factor levels are sorted (numbers
    numerically, strings as R sorts them in the C locale) unless the column is
    a pandas Categorical, whose category order is kept (unused categories are
    dropped). Coefficient names are ``display[combined]``,
    ``display[combined]:task[one_tone]`` (R calls them ``display1``,
    ``display1:task1``).

Estimation
    REML. The criterion is profiled over the residual variance and minimised
    over ``theta = sigma_subject / sigma_residual`` (lme4's parameter): a
    coarse grid brackets the minimum, then scipy's ``brentq`` finds the root of
    the analytic derivative; ``theta = 0`` (singular fit) when the derivative
    at 0 is not negative. This is one-dimensional, exact to rounding and cannot
    stall at a bad start, which is why it is done here rather than with
    statsmodels' MixedLM (whose ``bse_fe`` comes from the observed information
    and differs from lme4/SAS in the 3rd-4th digit on unbalanced data: 5e-4
    relative on tests/data/r_golden/study_missing.csv). All sums use the block structure of V (one block per subject,
    ``V_i^-1 = (I - c_i J) / sigma2_residual``), so nothing N x N is formed.
    The fixed-effect covariance is ``phi = (X' V^-1 X)^-1`` at the REML
    estimates (as lme4's ``vcov``, SAS's model-based covariance).

Tests and degrees of freedom (formulas in :mod:`analysis.ddf`)
    ``anova()``: Type III F tests, one per term, with lmerTest's (SAS-style)
    Type III contrast rows (see ``_type3_contrasts``; with sum contrasts and a
    hierarchical model they span the same hypothesis as the term's
    coefficients, and the row basis matters for the multi-df Satterthwaite df). ``ddf="satterthwaite"`` as lmerTest,
    ``ddf="kenward-roger"`` as pbkrtest (adjusted covariance ``phi_A``, scaled
    F). LS means (``lsmeans``) and their differences (``pairs``) as emmeans:
    equal weights over the levels of the factors not in the spec, numeric
    covariates at their mean; Satterthwaite df by default; with
    ``ddf="kenward-roger"`` the SE comes from ``phi_A`` and the df from
    pbkrtest's ``Lb_ddf`` (emmeans' ``lmer.df = "kenward-roger"``).

Agreement with R
    tests/test_mixed.py checks estimates, SEs, variance components, F, df, p,
    LS means and pairs against lme4 1.1-31, lmerTest 3.1-3, emmeans 1.8.4-1 and
    pbkrtest 0.5.2 (tests/data/r_golden/make_golden.R) to a relative 1e-4.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pandas as pd

from analysis import ddf as _ddf

__all__ = ["fit_mixed", "MixedFit", "parse_fixed"]

_ADJUST_METHODS = ("tukey", "none", "bonferroni", "holm")


# --------------------------------------------------------------------------- formula


def parse_fixed(fixed):
    """Terms of a fixed-effects formula right-hand side, ordered as R orders them.

    Parameters
    ----------
    fixed : str
        E.g. ``"display * task + video + position"``. Operators: ``+``,
        ``:`` (interaction), ``*`` (``a * b`` = ``a + b + a:b``).

    Returns
    -------
    list of tuple of str
        One tuple of variable names per term, main effects first, then by
        order of interaction, each group in order of appearance.
    """
    if not isinstance(fixed, str) or not fixed.strip():
        raise ValueError(f"fixed: expected a formula right-hand side such as "
                         f"'display * task + video', got {fixed!r}")
    bad = set(fixed) & set("-()^/|~%")
    if bad:
        raise ValueError(f"fixed: only '+', ':' and '*' are supported, got {''.join(sorted(bad))!r} "
                         f"in {fixed!r}; write the terms out, e.g. 'a * b + c'")
    terms: list[tuple[str, ...]] = []
    for chunk in fixed.split("+"):
        parts = [tuple(v.strip() for v in p.split(":")) for p in chunk.split("*")]
        if any(not v for p in parts for v in p):
            raise ValueError(f"fixed: empty term in {fixed!r}")
        for k in range(1, len(parts) + 1):
            for combo in itertools.combinations(parts, k):
                term: list[str] = []
                for p in combo:
                    term.extend(v for v in p if v not in term)
                if not any(set(t) == set(term) for t in terms):
                    terms.append(tuple(term))
    terms = [t for t in terms if t != ("1",)]
    return sorted(terms, key=len)  # stable: keeps order of appearance within a degree


# --------------------------------------------------------------------------- design


@dataclass(frozen=True)
class _Variable:
    name: str
    levels: tuple | None  # None: numeric covariate
    mean: float = 0.0  # numeric covariates: mean over the fitted rows

    def coding(self):
        """Sum-to-zero contrast matrix, shape (n_levels, n_levels - 1)."""
        k = len(self.levels)
        return np.vstack([np.eye(k - 1), -np.ones((1, k - 1))])

    def treatment_coding(self):
        """R's ``contr.treatment`` (first level the reference), shape (n_levels, n_levels - 1)."""
        k = len(self.levels)
        return np.vstack([np.zeros((1, k - 1)), np.eye(k - 1)])


def _sorted_levels(series):
    if isinstance(series.dtype, pd.CategoricalDtype):
        present = set(series.dropna().unique())
        return tuple(c for c in series.cat.categories if c in present)
    values = series.dropna().unique().tolist()
    try:
        return tuple(sorted(values))
    except TypeError:  # mixed types: sort by text
        return tuple(sorted(values, key=str))


def _row_product(blocks):
    """Row-wise Kronecker product, first block varying fastest (R's column order)."""
    out = blocks[0]
    for blk in blocks[1:]:
        out = (blk[:, :, None] * out[:, None, :]).reshape(out.shape[0], -1)
    return out


def _column_names(term, variables):
    names = []
    per_var = []
    for v in term:
        var = variables[v]
        per_var.append([v] if var.levels is None else [f"{v}[{lev}]" for lev in var.levels[:-1]])
    for combo in itertools.product(*reversed(per_var)):
        names.append(":".join(reversed(combo)))
    return names


# --------------------------------------------------------------------------- fit


def fit_mixed(data, dv, fixed, subject, *, factors=None):
    """REML fit of ``dv ~ fixed + (1 | subject)`` with sum-to-zero contrasts.

    Parameters
    ----------
    data : pandas.DataFrame
        Long format: one row per observation (e.g. one per run x trial).
    dv : str
        Column of the response (numeric).
    fixed : str
        Fixed part, a formula right-hand side, e.g.
        ``"display * task + video + position"`` (see :func:`parse_fixed`).
    subject : str
        Column of the random blocking factor (e.g. ``"run"``); any dtype.
    factors : sequence of str, optional
        Variables of ``fixed`` to treat as categorical. Default: the
        non-numeric ones. Pass e.g. ``["display", "task", "video", "position"]``
        to treat a numeric ``position`` as a factor.

    Returns
    -------
    MixedFit

    Raises
    ------
    ValueError
        A column is missing, the response is not numeric or constant, a factor
        has a single level, there are fewer than 2 subjects or no more rows than
        subjects, or the fixed-effects design is rank deficient (confounded terms).

    Notes
    -----
    Rows with a missing response (or a missing value in a model variable) are
    dropped, with a ``UserWarning`` that says how many; ``MixedFit.n_dropped``
    holds the count.
    """
    design, n_dropped = model_design(data, dv, fixed, subject, factors=factors)
    return MixedFit(design, dv=dv, fixed=fixed, subject=subject, n_dropped=n_dropped)


def model_design(data, dv, fixed, subject, *, factors=None):
    """The checked model matrices of :func:`fit_mixed` without the fit: ``(design, n_dropped)``.

    Same arguments, checks and errors as :func:`fit_mixed`; ``design`` holds
    ``x`` (N, p), ``y`` (N,), ``groups`` (N,) and the coding (used by
    :mod:`analysis.balanced` to build the closed-form tests on the very
    matrix the REML fit uses).
    """
    if not isinstance(data, pd.DataFrame):
        raise ValueError(f"data: expected a pandas DataFrame, got {type(data).__name__}")
    terms = parse_fixed(fixed)
    variables_used = list(dict.fromkeys(v for t in terms for v in t))
    for col in [dv, subject, *variables_used]:
        if col not in data.columns:
            raise ValueError(f"column {col!r} not in data (columns: {', '.join(map(str, data.columns))}); "
                             f"check the dv/fixed/subject arguments")
    if factors is None:
        factors = [v for v in variables_used if not pd.api.types.is_numeric_dtype(data[v])
                   or pd.api.types.is_bool_dtype(data[v])]
    factors = list(factors)
    for f in factors:
        if f not in variables_used:
            raise ValueError(f"factors: {f!r} is not a variable of fixed={fixed!r}")
    if not pd.api.types.is_numeric_dtype(data[dv]) or pd.api.types.is_bool_dtype(data[dv]):
        raise ValueError(f"column {dv!r} (the response): expected numbers, got dtype {data[dv].dtype}")
    for v in variables_used:
        if v not in factors and not pd.api.types.is_numeric_dtype(data[v]):
            raise ValueError(f"column {v!r}: not numeric, so it must be a factor; "
                             f"it was left out of factors={factors!r}")

    return _make_design(data, dv, fixed, subject, terms, variables_used, factors)


def _make_design(data, dv, fixed, subject, terms, variables_used, factors):
    """The model matrices of :func:`fit_mixed` (checked arguments): ``(_Design, n_dropped)``."""
    cols = [dv, subject, *variables_used]
    complete = data[cols].notna().all(axis=1)
    n_dropped = int((~complete).sum())
    if n_dropped:
        missing_in = [c for c in cols if data[c].isna().any()]
        warnings.warn(f"fit_mixed: dropped {n_dropped} of {len(data)} rows with missing values "
                      f"(in {', '.join(missing_in)})", UserWarning, stacklevel=2)
    frame = data.loc[complete, cols]

    subj_codes, subj_levels = pd.factorize(frame[subject], sort=True)
    if len(subj_levels) < 2:
        raise ValueError(f"column {subject!r} (subject): need at least 2 subjects for a random "
                         f"intercept, got {len(subj_levels)}")

    if len(subj_levels) >= len(frame):
        raise ValueError(f"column {subject!r} (subject): {len(subj_levels)} subjects in {len(frame)} rows; "
                         f"a random intercept needs more rows than subjects (repeated measures)")
    if frame[dv].nunique() < 2:
        raise ValueError(f"column {dv!r} (the response): constant ({frame[dv].iloc[0]!r}) in all "
                         f"{len(frame)} rows; there is nothing to model")

    variables = {}
    for v in variables_used:
        if v in factors:
            levels = _sorted_levels(frame[v])
            if len(levels) < 2:
                raise ValueError(f"column {v!r}: a factor needs at least 2 levels in the fitted rows, "
                                 f"got {len(levels)} ({list(levels)!r}); drop it from fixed")
            variables[v] = _Variable(v, levels)
        else:
            variables[v] = _Variable(v, None, float(frame[v].astype(float).mean()))

    blocks = {}
    level_codes = {}
    for v, var in variables.items():
        if var.levels is None:
            blocks[v] = frame[v].to_numpy(dtype=float)[:, None]
        else:
            level_codes[v] = pd.Categorical(frame[v], categories=list(var.levels)).codes
            blocks[v] = var.coding()[level_codes[v]]
    x_parts = [np.ones((len(frame), 1))]
    names = ["(Intercept)"]
    slices = {}
    for term in terms:
        for sub in itertools.combinations(term, len(term) - 1):
            if sub and not any(set(sub) == set(t) for t in terms):
                raise ValueError(f"fixed: the interaction {':'.join(term)!r} needs its lower-order term "
                                 f"{':'.join(sub)!r} in the model; write it with '*', e.g. "
                                 f"{' * '.join(term)!r}")
        cols_t = _row_product([blocks[v] for v in term])
        start = sum(p.shape[1] for p in x_parts)
        slices[":".join(term)] = slice(start, start + cols_t.shape[1])
        x_parts.append(cols_t)
        names.extend(_column_names(term, variables))
    x = np.hstack(x_parts)
    y = frame[dv].to_numpy(dtype=float)
    n_obs, n_fe = x.shape
    rank = np.linalg.matrix_rank(x)
    if rank < n_fe:
        raise ValueError(f"fixed={fixed!r}: the design has {n_fe} coefficients but rank {rank} "
                         f"(terms confounded in these {n_obs} rows); remove a term or add data")
    if n_obs - n_fe < 1:
        raise ValueError(f"fixed={fixed!r}: {n_fe} coefficients but only {n_obs} rows")

    return _Design(x=x, y=y, groups=subj_codes, n_groups=len(subj_levels),
                   names=tuple(names), slices=slices, terms=tuple(terms),
                   variables=variables, columns={v: blocks[v] for v in variables
                                                 if variables[v].levels is None},
                   level_codes=level_codes), n_dropped


@dataclass(frozen=True)
class _Design:
    x: np.ndarray  # (N, p)
    y: np.ndarray  # (N,)
    groups: np.ndarray  # (N,) subject index 0..m-1
    n_groups: int
    names: tuple
    slices: dict
    terms: tuple
    variables: dict
    columns: dict  # numeric covariate -> (N, 1) values
    level_codes: dict  # factor -> (N,) level index


def _zapsmall(a, digits=7):
    """R's ``zapsmall``: round to ``digits`` significant digits of the largest entry."""
    mx = np.max(np.abs(a)) if a.size else 0.0
    if mx <= 0:
        return a
    return np.round(a, max(0, digits - int(np.ceil(np.log10(mx)))))


def _type3_contrasts(design):
    """lmerTest's Type III contrast matrices, one (q, p) matrix per term.

    The hypothesis of a term does not depend on how its rows are chosen (the F
    statistic and the Kenward-Roger df are invariant), but lmerTest's
    multi-df Satterthwaite df is not: it combines the df of the eigen-rotated
    rows. So the rows are built as lmerTest 3.1 ``get_contrasts_type3`` builds
    them (SAS-style): the over-parameterised dummy design ``rdX`` expressed in
    the treatment-coded design ``Xt`` (``L = (Xt^+ rdX)'``); from the highest
    order term down, each term's columns are replaced by their residuals after
    least-squares projection on the columns of the terms that contain it;
    the term's rows are the rows of ``L`` of ``Xt``'s columns, and are mapped to
    this model's sum coding with ``Xt^+ X``. Values are rounded like R's
    ``zapsmall`` where lmerTest does.
    """
    variables, terms = design.variables, design.terms
    n = design.x.shape[0]

    def block(term, kind):
        parts = []
        for v in term:
            var = variables[v]
            if var.levels is None:
                parts.append(design.columns[v])
            elif kind == "treatment":
                parts.append(var.treatment_coding()[design.level_codes[v]])
            else:  # full dummies, one column per level
                parts.append(np.eye(len(var.levels))[design.level_codes[v]])
        return _row_product(parts)

    xt_parts, rd_parts = [np.ones((n, 1))], [np.ones((n, 1))]
    xt_cols, rd_rows_of_xt = {}, [0]
    xt_start, rd_start = 1, 1
    for term in terms:
        bt, br = block(term, "treatment"), block(term, "dummy")
        xt_cols[term] = np.arange(xt_start, xt_start + bt.shape[1])
        # the rdX column of each Xt column: the same level combination (first
        # variable fastest in both; Xt skips each factor's first level)
        sizes = [1 if variables[v].levels is None else len(variables[v].levels) for v in term]
        ranges = [range(1) if variables[v].levels is None else range(1, k)
                  for v, k in zip(term, sizes)]
        strides = np.cumprod([1] + sizes[:-1])
        for combo in itertools.product(*reversed(ranges)):
            idx = sum(j * st for j, st in zip(reversed(combo), strides))
            rd_rows_of_xt.append(rd_start + idx)
        xt_parts.append(bt)
        rd_parts.append(br)
        xt_start += bt.shape[1]
        rd_start += br.shape[1]
    xt, rdx = np.hstack(xt_parts), np.hstack(rd_parts)
    xt_pinv = np.linalg.pinv(xt)
    l_mat = _zapsmall((xt_pinv @ rdx).T)  # (n_rd, p)
    order = sorted(range(len(terms)), key=lambda i: -len(terms[i]))  # stable
    for i in order:
        term = terms[i]
        num_t = {v for v in term if variables[v].levels is None}
        # lmerTest's containment: a strict superset whose extra variables are factors
        containers = [t for t in terms if set(term) < set(t)
                      and {v for v in t if variables[v].levels is None} == num_t]
        if not containers:
            continue
        cols_c = np.concatenate([xt_cols[t] for t in containers])
        a, b = l_mat[:, cols_c], l_mat[:, xt_cols[term]]
        coef = np.linalg.lstsq(a, b, rcond=None)[0]
        l_mat[:, xt_cols[term]] = _zapsmall(b - a @ coef)
    l_mat = l_mat[rd_rows_of_xt]  # (p, p): rows of Xt's columns
    to_sum = _zapsmall(xt_pinv @ design.x)  # (p, p): Xt coefficients -> this model's
    out = {}
    for term in terms:
        lt = l_mat[:, xt_cols[term]].T
        lt = lt[np.abs(lt).sum(axis=1) > 1e-8]
        out[":".join(term)] = lt @ to_sum
    return out


def _group_sum(values, groups, n_groups):
    """Per-subject sums of the rows of ``values`` (shape (N,) or (N, k))."""
    out = np.zeros((n_groups,) + values.shape[1:])
    np.add.at(out, groups, values)
    return out


class MixedFit:
    """A REML fit of ``dv ~ fixed + (1 | subject)``; made by :func:`fit_mixed`.

    Attributes
    ----------
    n_obs, n_subjects : int
        Rows used and subjects.
    n_dropped : int
        Rows dropped for missing values.
    variance_components : dict
        ``{"subject": sigma2_subject, "residual": sigma2_residual}`` (variances).
    theta : float
        ``sigma_subject / sigma_residual`` (lme4's ``theta``).
    reml_criterion : float
        -2 x the restricted log likelihood at the optimum (lme4's ``REMLcrit``).
    coef_names : tuple of str
        Names of the fixed-effect coefficients, in model-matrix order.
    beta : ndarray, shape (p,)
        Fixed-effect estimates, in ``coef_names`` order.
    """

    def __init__(self, design, *, dv, fixed, subject, n_dropped):
        self._d = design
        self.dv, self.fixed, self.subject = dv, fixed, subject
        self.n_dropped = n_dropped
        self.n_obs = int(design.x.shape[0])
        self.n_subjects = int(design.n_groups)
        self.coef_names = design.names
        x, y, g, m = design.x, design.y, design.groups, design.n_groups
        self._n_i = np.bincount(g, minlength=m).astype(float)
        self._ztx = _group_sum(x, g, m)  # (m, p)
        self._zty = _group_sum(y, g, m)  # (m,)
        self._xtx = x.T @ x
        self._xty = x.T @ y
        self._yty = float(y @ y)
        self.theta = self._optimise_theta()
        crit, beta, sigma2 = self._profiled(self.theta)
        self.reml_criterion = float(crit)
        self.beta = beta
        self._s_e = float(sigma2)
        self._s_b = float(self.theta ** 2 * sigma2)
        self.variance_components = {"subject": self._s_b, "residual": self._s_e}
        self._pieces()

    # ----------------------------------------------------------------- REML
    def _profiled(self, theta):
        """Profiled REML criterion at ``theta``: (criterion, beta, sigma2_residual)."""
        gamma = theta * theta
        c = gamma / (1.0 + self._n_i * gamma)
        a = self._xtx - self._ztx.T @ (c[:, None] * self._ztx)
        b = self._xty - self._ztx.T @ (c * self._zty)
        yhy = self._yty - float(np.sum(c * self._zty ** 2))
        chol = np.linalg.cholesky(a)
        beta = np.linalg.solve(a, b)
        rss = yhy - float(beta @ b)
        dof = self.n_obs - len(beta)
        sigma2 = rss / dof
        crit = (np.sum(np.log1p(self._n_i * gamma)) + 2.0 * np.sum(np.log(np.diag(chol)))
                + dof * (1.0 + np.log(2.0 * np.pi * sigma2)))
        return crit, beta, sigma2

    def _dcrit_dgamma(self, gamma):
        """Derivative of the profiled REML criterion with respect to gamma = theta^2.

        d/dgamma [(N - p) log sigma2(gamma) + sum log(1 + n_i gamma) + log|X' H^-1 X|]
        = sum n_i w_i - tr((X'H^-1X)^-1 (Z'H^-1X)'(Z'H^-1X)) - (N - p) sum w_i^2 (Z'r)_i^2 / rss,
        with H = I + gamma Z Z', w_i = 1 / (1 + n_i gamma), r = y - X beta(gamma).
        """
        w = 1.0 / (1.0 + self._n_i * gamma)
        c = gamma * w
        a = self._xtx - self._ztx.T @ (c[:, None] * self._ztx)
        b = self._xty - self._ztx.T @ (c * self._zty)
        beta = np.linalg.solve(a, b)
        rss = self._yty - float(np.sum(c * self._zty ** 2)) - float(beta @ b)
        zthx = w[:, None] * self._ztx  # Z' H^-1 X
        ztr = self._zty - self._ztx @ beta  # Z' r
        dof = self.n_obs - len(beta)
        return (float(np.sum(self._n_i * w)) - float(np.sum(np.linalg.solve(a, zthx.T) * zthx.T))
                - dof * float(np.sum((w * ztr) ** 2)) / rss)

    def _optimise_theta(self):
        # The profiled criterion is smooth and 1-D: a coarse grid over
        # theta in [0, 1e3] brackets the global minimum, then the root of its
        # analytic derivative in gamma = theta^2 is found with Brent's method to
        # full precision (bounded minimisation alone stops at ~1e-8 relative,
        # which shows in the 8th digit of the df). theta = 0 (a singular fit) is
        # the optimum when the derivative there is not negative.
        beta_ols = np.linalg.solve(self._xtx, self._xty)
        rss_ols = self._yty - float(beta_ols @ self._xty)
        if rss_ols <= 1e-14 * self._yty:
            raise ValueError(f"column {self.dv!r} (the response): the fixed part {self.fixed!r} fits it "
                             f"exactly (residual variance 0); there is no error to estimate")
        grid = np.concatenate([[0.0], np.logspace(-3, 3, 49)])
        values = np.array([self._profiled(t)[0] for t in grid])
        i = int(np.argmin(values))
        if i == len(grid) - 1:
            raise RuntimeError("REML optimisation: the subject variance is unbounded "
                               "(residual variance ~ 0); check the data")
        if i == 0 and self._dcrit_dgamma(0.0) >= 0.0:
            return 0.0
        from scipy import optimize  # imported where used: every `wisar` command imports this module

        lo, hi = grid[max(i - 1, 0)] ** 2, grid[i + 1] ** 2
        f_lo, f_hi = self._dcrit_dgamma(lo), self._dcrit_dgamma(hi)
        if f_lo < 0.0 < f_hi:
            gamma = optimize.brentq(self._dcrit_dgamma, lo, hi, xtol=1e-14, rtol=4 * np.finfo(float).eps,
                                    maxiter=200)
            return float(np.sqrt(gamma))
        # No sign change in the bracket (should not happen): minimise directly.
        res = optimize.minimize_scalar(lambda t: self._profiled(t)[0], bounds=(np.sqrt(lo), np.sqrt(hi)),
                                       method="bounded", options={"xatol": 1e-12})
        if not res.success:
            raise RuntimeError(f"REML optimisation did not converge: {res.message}")
        return float(res.x) if res.fun < values[i] else float(grid[i])

    def _pieces(self):
        """phi, P_k, Q_kl, traces, observed Hessian and Jacobians for the df methods."""
        d = self._d
        x, g = d.x, d.groups
        s_e, gamma = self._s_e, self.theta ** 2
        n_i = self._n_i
        w = 1.0 / (1.0 + n_i * gamma)  # (m,)
        c = gamma * w
        vinv_x = (x - (c[:, None] * self._ztx)[g]) / s_e  # V^-1 X, (N, p)
        zt_vinv_x = (w[:, None] * self._ztx) / s_e  # Z' V^-1 X, (m, p)
        phi = np.linalg.inv(x.T @ vinv_x)
        phi = 0.5 * (phi + phi.T)
        p1 = -zt_vinv_x.T @ zt_vinv_x
        p2 = -vinv_x.T @ vinv_x
        ztvz = n_i * w / s_e  # diag of Z' V^-1 Z
        zt_vinv_vinv_x = (w[:, None] * _group_sum(vinv_x, g, d.n_groups)) / s_e  # Z'V^-1 V^-1 X
        q11 = zt_vinv_x.T @ (ztvz[:, None] * zt_vinv_x)
        q12 = zt_vinv_x.T @ zt_vinv_vinv_x
        vinv_vinv_x = (vinv_x - (c[:, None] * _group_sum(vinv_x, g, d.n_groups))[g]) / s_e
        q22 = vinv_x.T @ vinv_vinv_x
        self._phi = phi
        self._p_mats = np.stack([p1, p2])
        self._q_mats = np.array([[q11, q12], [q12.T, q22]])
        k11 = float(np.sum(ztvz ** 2))
        k12 = float(np.sum(n_i * w ** 2)) / s_e ** 2
        k22 = float(np.sum(n_i * (1 - c) ** 2 + n_i * (n_i - 1) * c ** 2)) / s_e ** 2
        self._ktrace = np.array([[k11, k12], [k12, k22]])
        # Expected information part: tr(P G_k P G_l), P the REML projection.
        phi_p = np.einsum("ij,kjl->kil", phi, self._p_mats)
        tr_pgpg = np.empty((2, 2))
        for k in range(2):
            for l in range(2):
                tr_pgpg[k, l] = (self._ktrace[k, l] - 2.0 * np.sum(phi * self._q_mats[k, l].T)
                                 + np.sum(phi_p[k] * phi_p[l].T))
        # Observed Hessian of the REML deviance in (sigma2_subject, sigma2_residual):
        # H_kl = -tr(P G_k P G_l) + 2 a_k' P a_l with a_k = G_k P y.
        resid = d.y - x @ self.beta
        u = self._vinv(resid, c)  # P y = V^-1 (y - X beta)
        a = [_group_sum(u, g, d.n_groups)[g], u]  # Z Z' u, u
        vinv_a = [self._vinv(ak, c) for ak in a]
        xt_vinv_a = [x.T @ va for va in vinv_a]
        hess = np.empty((2, 2))
        for k in range(2):
            for l in range(2):
                apa = float(a[k] @ vinv_a[l]) - float(xt_vinv_a[k] @ phi @ xt_vinv_a[l])
                hess[k, l] = -tr_pgpg[k, l] + 2.0 * apa
        self._hessian = 0.5 * (hess + hess.T)
        self._jac = -np.einsum("ij,kjl,lm->kim", phi, self._p_mats, phi)  # d phi / d sigma2_k
        if self.theta == 0.0:
            # At the boundary lmerTest's derivative in theta (of theta^2) is 0:
            # the subject variance does not enter the Satterthwaite df.
            self._vcov_varpar = np.diag([0.0, 2.0 / self._hessian[1, 1]])
        else:
            evals, evecs = np.linalg.eigh(self._hessian)
            if np.any(evals <= 0):
                warnings.warn("REML Hessian not positive definite; Satterthwaite df unreliable",
                              RuntimeWarning, stacklevel=2)
            pos = evals > 1e-8 * np.max(np.abs(evals))
            self._vcov_varpar = 2.0 * (evecs[:, pos] / evals[pos]) @ evecs[:, pos].T

    def _vinv(self, vec, c):
        """V^-1 vec for a vector of length N; ``c_i = gamma / (1 + n_i gamma)``."""
        g = self._d.groups
        return (vec - (c * _group_sum(vec, g, self._d.n_groups))[g]) / self._s_e

    @cached_property
    def _type3(self):
        return _type3_contrasts(self._d)

    @cached_property
    def _kr(self):
        return _ddf.kenward_roger_vcov(phi=self._phi, p_mats=self._p_mats,
                                       q_mats=self._q_mats, ktrace=self._ktrace)

    @property
    def vcov(self):
        """Covariance of the fixed effects ``(X' V^-1 X)^-1``, DataFrame (p, p)."""
        return pd.DataFrame(self._phi, index=self.coef_names, columns=self.coef_names)

    @property
    def vcov_kenward_roger(self):
        """Kenward-Roger adjusted covariance ``phi_A`` of the fixed effects, DataFrame (p, p)."""
        return pd.DataFrame(self._kr[0], index=self.coef_names, columns=self.coef_names)

    # ----------------------------------------------------------------- contrasts
    def _check_ddf(self, ddf):
        if ddf not in _ddf.DDF_METHODS:
            raise ValueError(f"ddf: expected one of {_ddf.DDF_METHODS}, got {ddf!r}")

    def _contrast_rows(self, l_mat, ddf):
        """estimate, se, df for each row of ``l_mat`` (shape (k, p))."""
        l_mat = np.atleast_2d(l_mat)
        est = l_mat @ self.beta
        if ddf == "satterthwaite":
            cov = self._phi
            dfs = [_ddf.satterthwaite_df(row, phi=self._phi, jac=self._jac,
                                         vcov_varpar=self._vcov_varpar) for row in l_mat]
        else:
            cov, w_mat = self._kr
            dfs = [_ddf.kenward_roger_ftest(row, self.beta, phi=self._phi, phi_a=cov,
                                            p_mats=self._p_mats, w_mat=w_mat)[1] for row in l_mat]
        se = np.sqrt(np.einsum("ij,jk,ik->i", l_mat, cov, l_mat))
        return est, se, np.array(dfs, dtype=float)

    @property
    def fixed_effects(self):
        """Fixed-effect estimates with Satterthwaite t tests (as lmerTest's ``summary``).

        Returns
        -------
        DataFrame
            Columns ``name, estimate, se, df, t, p`` (two-sided p), one row per
            coefficient in model-matrix order.
        """
        from scipy import stats  # imported where used: about 1 s, and every `wisar` command imports this module

        est, se, dfs = self._contrast_rows(np.eye(len(self.beta)), "satterthwaite")
        t = est / se
        return pd.DataFrame({"name": list(self.coef_names), "estimate": est, "se": se,
                             "df": dfs, "t": t, "p": 2.0 * stats.t.sf(np.abs(t), dfs)})

    def anova(self, *, ddf="satterthwaite"):
        """Type III F tests of the fixed terms.

        Parameters
        ----------
        ddf : {"satterthwaite", "kenward-roger"}
            Denominator df (and, for Kenward-Roger, the adjusted covariance and
            scaled F), as ``lmerTest::anova(m, type = 3, ddf = ...)``.

        Returns
        -------
        DataFrame
            Columns ``term, num_df, den_df, F, p``, one row per term in model order.
        """
        from scipy import stats  # imported where used: about 1 s, and every `wisar` command imports this module

        self._check_ddf(ddf)
        rows = []
        for term, l_mat in self._type3.items():
            if ddf == "satterthwaite":
                q, den, f = _ddf.satterthwaite_ftest(l_mat, self.beta, phi=self._phi, jac=self._jac,
                                                     vcov_varpar=self._vcov_varpar)
            else:
                phi_a, w_mat = self._kr
                q, den, f, _ = _ddf.kenward_roger_ftest(l_mat, self.beta, phi=self._phi, phi_a=phi_a,
                                                        p_mats=self._p_mats, w_mat=w_mat)
            rows.append({"term": term, "num_df": q, "den_df": den, "F": f,
                         "p": float(stats.f.sf(f, q, den))})
        return pd.DataFrame(rows, columns=["term", "num_df", "den_df", "F", "p"])

    def _spec_factors(self, spec):
        if isinstance(spec, str):
            facs = [s.strip() for s in spec.split(":")]
        else:
            facs = list(spec)
        for f in facs:
            var = self._d.variables.get(f)
            if var is None or var.levels is None:
                known = [v for v, var in self._d.variables.items() if var.levels is not None]
                raise ValueError(f"spec: {f!r} is not a factor of the model; expected one of {known} "
                                 f"or an interaction like 'display:task'")
        if len(set(facs)) != len(facs):
            raise ValueError(f"spec: factor repeated in {spec!r}")
        return facs

    def _lsmean_matrix(self, facs):
        """Level combinations (first factor slowest) and their L rows, shape (k, p)."""
        variables = self._d.variables
        combos = list(itertools.product(*[variables[f].levels for f in facs]))
        rows = []
        for combo in combos:
            at = dict(zip(facs, combo))
            parts = [np.ones(1)]
            for term in self._d.terms:
                blocks = []
                for v in term:
                    var = variables[v]
                    if var.levels is None:
                        blocks.append(np.array([[var.mean]]))
                    elif v in at:
                        blocks.append(var.coding()[[var.levels.index(at[v])]])
                    else:  # equal weights over the levels (0 for sum contrasts)
                        blocks.append(var.coding().mean(axis=0, keepdims=True))
                parts.append(_row_product(blocks)[0])
            rows.append(np.concatenate(parts))
        return combos, np.array(rows)

    def lsmeans(self, spec, *, ddf="satterthwaite", level=0.95):
        """Least-squares (estimated marginal) means, as ``emmeans(m, ~ spec)``.

        Parameters
        ----------
        spec : str
            A factor or an interaction of factors: ``"display"``,
            ``"task"``, ``"display:task"``.
        ddf : {"satterthwaite", "kenward-roger"}
            Satterthwaite: SE from ``phi``. Kenward-Roger: SE from ``phi_A``,
            df from pbkrtest's ``Lb_ddf``.
        level : float
            Confidence level of ``lower``/``upper`` (t quantile on ``df``).

        Returns
        -------
        DataFrame
            One column per factor of ``spec`` (its levels; the first factor
            varies slowest), then ``lsmean, se, df, lower, upper``. Means weight
            the levels of the other factors equally and put numeric covariates
            at their mean.
        """
        self._check_ddf(ddf)
        facs = self._spec_factors(spec)
        combos, l_mat = self._lsmean_matrix(facs)
        est, se, dfs = self._contrast_rows(l_mat, ddf)
        from scipy import stats  # imported where used: about 1 s, and every `wisar` command imports this module

        half = stats.t.ppf(0.5 + level / 2.0, dfs) * se
        out = pd.DataFrame(combos, columns=facs)
        out["lsmean"], out["se"], out["df"] = est, se, dfs
        out["lower"], out["upper"] = est - half, est + half
        return out

    def pairs(self, spec, *, ddf="satterthwaite", adjust="tukey"):
        """Pairwise differences of LS means, as ``pairs(emmeans(m, ~ spec))``.

        Parameters
        ----------
        spec : str
            As for :meth:`lsmeans`, e.g. ``"display"``.
        ddf : {"satterthwaite", "kenward-roger"}
        adjust : {"tukey", "none", "bonferroni", "holm"}
            Multiplicity adjustment of ``p`` for more than two means. The
            default is emmeans' Tukey (studentized range on ``df`` for ``k``
            means: ``p = P(Q_k,df > sqrt(2) |t|)``). With two means every
            method gives the unadjusted two-sided t test p.

        Returns
        -------
        DataFrame
            Columns ``contrast`` ("combined - side_by_side"; levels of an
            interaction joined by a space), ``estimate, se, df, t, p``, one row per
            pair in level order (i < j: mean_i - mean_j).
        """
        self._check_ddf(ddf)
        if adjust not in _ADJUST_METHODS:
            raise ValueError(f"adjust: expected one of {_ADJUST_METHODS}, got {adjust!r}")
        facs = self._spec_factors(spec)
        combos, l_means = self._lsmean_matrix(facs)
        labels = [" ".join(map(str, c)) for c in combos]
        pairs_idx = list(itertools.combinations(range(len(combos)), 2))
        l_mat = np.array([l_means[i] - l_means[j] for i, j in pairs_idx])
        est, se, dfs = self._contrast_rows(l_mat, ddf)
        t = est / se
        from scipy import stats  # imported where used: about 1 s, and every `wisar` command imports this module

        p_raw = 2.0 * stats.t.sf(np.abs(t), dfs)
        k = len(combos)
        if k <= 2 or adjust == "none":
            p = p_raw
        elif adjust == "tukey":
            p = np.array([stats.studentized_range.sf(math.sqrt(2.0) * abs(ti), k, di)
                          for ti, di in zip(t, dfs)])
        elif adjust == "bonferroni":
            p = np.minimum(p_raw * len(pairs_idx), 1.0)
        else:  # holm
            order = np.argsort(p_raw)
            stepped = np.maximum.accumulate(p_raw[order] * (len(p_raw) - np.arange(len(p_raw))))
            p = np.empty_like(p_raw)
            p[order] = np.minimum(stepped, 1.0)
        return pd.DataFrame({"contrast": [f"{labels[i]} - {labels[j]}" for i, j in pairs_idx],
                             "estimate": est, "se": se, "df": dfs, "t": t, "p": p})

    def __repr__(self):
        vc = self.variance_components
        return (f"MixedFit({self.dv} ~ {self.fixed} + (1 | {self.subject}); n_obs={self.n_obs}, "
                f"n_subjects={self.n_subjects}, sigma2_subject={vc['subject']:.6g}, "
                f"sigma2_residual={vc['residual']:.6g})")
