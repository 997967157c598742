"""The thesis' tables from a scored study (thesis 2.4 and 3.5, Tables 2.1, 2.2, 3.2-3.6).

Input is the long ``trials`` table of :mod:`analysis.scoring` (one row per
run x study trial), its ``detections`` table and the stacked questionnaires.
Every model is the one of the thesis: "mixed models ANOVA with subjects as a
random blocking factor; all other variables fixed effects; results as Least
Squares Means", i.e. per response::

    fit_mixed(trials, dv, "display * task + video + position", "run",
              factors=["display", "task", "video", "position"])

(:func:`analysis.mixed.fit_mixed`: REML, Type III F tests, emmeans-style LS
means). Rows whose response is empty (a trial without answers, a video
without targets for the detection rate) are left out of that response's
model. A response that is constant, or whose fit fails, gets no model and a
note saying why.

Functions return DataFrames with documented columns (pingouin's shape);
:mod:`analysis.report` lays them out. Numbers are kept unrounded here; the
``"LS mean (SE)"`` strings use 4 decimals as the thesis does.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from itertools import product
from typing import Callable

import numpy as np
import pandas as pd

from wisar_common.errors import InputError
from wisar_common.formats.protocol import Protocol

#: The columns that are factors of the model, and the subject (random) factor. The fixed part of
#: the model is the protocol's (``[analysis] fixed``; thesis 3.5: display * task + video + position).
FACTORS = ("display", "task", "video", "position")
SUBJECT = "run"

#: Responses modelled, in report order, with their labels.
RESPONSES = {
    "false_positives": "False Positives",
    "miscounted_tones": "Miscounted Tones",
    "tone_confidence": "Tone Counting Confidence",
    "marked_all_confidence": "Marked-All Confidence",
    "missed_reported": "Objects Reported Missed",
    "detection_rate": "Detection Rate",
}
#: The responses modelled for each target kind a protocol adds to the thesis' two (:func:`kind_responses`),
#: as ``KIND_<suffix>``: the kind's per-trial detection rate (its hits / its targets) and false positives.
KIND_RESPONSES = ("detection_rate", "false_positives")
#: LS-means specifications computed for every response.
LSMEAN_SPECS = ("display", "task", "display:task")
#: Extra LS-means specifications for some responses (the per-video detection table).
EXTRA_LSMEAN_SPECS = {"detection_rate": ("video",)}



@dataclass(frozen=True)
class Levels:
    """The design's levels as the tables and figures show them, from the protocol the sessions used.

    Attributes
    ----------
    display_order, task_order : tuple of str
        Level keys in table order (the protocol's ``[analysis]`` orders; thesis: Combined before
        Side-By-Side, Two Tone before Single Tone).
    display_labels, task_labels : dict
        Key -> label.
    display_colours : dict
        Display key -> report colour.
    fixed : str
        The model's fixed part.
    per_run : int
        How often each participant sees each display x task cell (study videos / cells).
    block_size : int
        Runs in one balanced block of the design.
    name : str
        The protocol's name.
    factors : tuple of wisar_common.formats.protocol.Factor
        The protocol's extra factors (``[[factors]]``), each a column of ``trials`` and a factor of the
        model; their levels in the file's order are the tables' order. Empty in the thesis.
    """

    display_order: tuple[str, ...]
    task_order: tuple[str, ...]
    display_labels: dict
    task_labels: dict
    display_colours: dict
    fixed: str
    per_run: int
    block_size: int
    name: str
    factors: tuple = ()

    @property
    def factor_keys(self) -> tuple[str, ...]:
        return tuple(f.key for f in self.factors)

    @property
    def model_factors(self) -> tuple[str, ...]:
        """The model's factor columns: :data:`FACTORS` and the extra factors."""
        return FACTORS + self.factor_keys

    def order_of(self, column: str) -> tuple[str, ...]:
        """The level keys of ``column`` (``display``, ``task`` or an extra factor) in table order."""
        if column == "display":
            return self.display_order
        if column == "task":
            return self.task_order
        return next(f.level_keys for f in self.factors if f.key == column)

    def labels_of(self, column: str) -> dict:
        """Level key -> label of ``column``."""
        if column == "display":
            return self.display_labels
        if column == "task":
            return self.task_labels
        return {lv.key: lv.label for f in self.factors if f.key == column for lv in f.levels}

    def name_of(self, column: str) -> str:
        """The column's name in tables: ``Display Method``, ``Secondary Task`` or the factor's label."""
        return {"display": "Display Method", "task": "Secondary Task"}.get(column) or next(
            f.label for f in self.factors if f.key == column)

    @classmethod
    def of(cls, protocol) -> "Levels":
        """The levels of a :class:`wisar_common.formats.protocol.Protocol`."""
        return cls(display_order=protocol.display_order, task_order=protocol.task_order,
                   display_labels={d.key: d.label for d in protocol.displays},
                   task_labels={t.key: t.label for t in protocol.tasks},
                   display_colours={d.key: d.colour for d in protocol.displays}, fixed=protocol.fixed,
                   per_run=protocol.study_videos // len(protocol.cells), block_size=protocol.block_size,
                   name=protocol.name, factors=tuple(getattr(protocol, "factors", ())))

    @staticmethod
    @functools.lru_cache(maxsize=1)
    def default() -> "Levels":
        """The levels of the preset ``thesis2009`` (for tables made without a protocol)."""
        from stimuli.fusion.modes import read_protocol  # the default design, read once

        return Levels.of(read_protocol())

    def check(self, trials: pd.DataFrame) -> None:
        """Refuse rows whose display, task or extra factor is not a level (an unknown level is never dropped)."""
        missing = [f for f in self.factor_keys if f not in trials]
        if missing:
            raise InputError(f"no column {missing[0]!r}: protocol {self.name!r} has the factor {missing[0]!r}, but the "
                             "trials do not name its level; score the sessions of that protocol")
        for col, order in (("display", self.display_order), ("task", self.task_order),
                           *((f.key, f.level_keys) for f in self.factors)):
            if col in trials:
                unknown = sorted(set(trials[col].astype(str)) - set(order))
                if unknown:
                    raise InputError(f"{col} {unknown[0]!r} is not a level of protocol {self.name!r} "
                                     f"(its levels are {list(order)}); analyse these sessions with their own "
                                     "protocol")

FitFunction = Callable[..., object]


def added_kinds(protocol: Protocol | None) -> tuple[str, ...]:
    """The protocol's target kinds beyond the thesis' person and circle, in its ``[[targets]]`` order
    (``stimuli.stimulus_set.TARGET_KINDS``); None: the preset, none."""
    from stimuli.stimulus_set import TARGET_KINDS

    kinds = protocol.targets.kind_names if protocol is not None else ()
    return tuple(k for k in kinds if k not in TARGET_KINDS)


def kind_responses(protocol: Protocol | None) -> tuple[str, ...]:
    """The per-kind responses the analysis models by default, derived from the protocol's ``[[targets]]``.

    For each kind beyond the thesis' person and circle (``stimuli.stimulus_set.TARGET_KINDS``), in the
    protocol's order: ``KIND_detection_rate`` and ``KIND_false_positives`` (:data:`KIND_RESPONSES`). The
    thesis' kinds get none (their per-kind columns are in trials.csv; the thesis modelled both kinds
    together), so the preset's responses are :data:`RESPONSES` as before. None: the preset.
    """
    return tuple(f"{k}_{r}" for k in added_kinds(protocol) for r in KIND_RESPONSES)


def response_label(response: str) -> str:
    """A response's label in tables: :data:`RESPONSES`'s, ``Detection Rate (vehicle)`` for a kind's own."""
    if response in RESPONSES:
        return RESPONSES[response]
    for r in KIND_RESPONSES:
        if response.endswith("_" + r):
            return f"{RESPONSES[r]} ({response[:-len(r) - 1]})"
    return response


def with_kind_rates(trials: pd.DataFrame, kinds) -> pd.DataFrame:
    """``trials`` with ``KIND_detection_rate`` (the kind's hits / its targets; NaN in a trial without one of
    them) for each of ``kinds``: the per-kind response :func:`kind_responses` names."""
    out = trials.copy()
    for k in kinds:
        n = out[f"{k}_targets"].astype(float)
        out[f"{k}_detection_rate"] = (out[f"{k}_hits"].astype(float) / n).where(n > 0)
    return out


def _fit_function() -> FitFunction:
    from analysis.mixed import fit_mixed

    return fit_mixed


def fmt_est(value: float, se: float) -> str:
    """``"1.8454 (0.3033)"``: an LS mean with its standard error, 4 decimals (thesis layout)."""
    return f"{value:.4f} ({se:.4f})"


def fmt_p(p: float) -> str:
    """A p value with 4 decimals, ``"< 0.0001"`` below that (thesis: "p < 0.0001")."""
    if p is None or not np.isfinite(p):
        return "n/a"
    return "< 0.0001" if p < 0.0001 else f"{p:.4f}"


def p_text(p: float) -> str:
    """``"p = 0.0417"``, or ``"p < 0.0001"``."""
    s = fmt_p(p)
    return f"p {s}" if s.startswith("<") else f"p = {s}"


# --------------------------------------------------------------------------- models


@dataclass(frozen=True)
class ResponseModel:
    """One response's mixed model results.

    Attributes
    ----------
    response : str
    n : int
        Rows used (trials with a value).
    anova : DataFrame
        ``term, num_df, den_df, F, p`` (Type III).
    lsmeans : dict
        Spec (``"display"``, ``"task"``, ``"display:task"``) -> DataFrame
        ``<factors>, lsmean, se, df, lower, upper``.
    pairs : dict
        Factor (``"display"``, ``"task"``) -> DataFrame ``contrast, estimate, se, df, t, p``.
    variance_components : dict
        ``{"subject": variance, "residual": variance}``.
    """

    response: str
    n: int
    anova: pd.DataFrame
    lsmeans: dict
    pairs: dict
    variance_components: dict

    def p(self, term: str) -> float:
        """The ANOVA p value of ``term`` (``"display"``, ``"display:task"``, ``"video"``, ...)."""
        row = self.anova[self.anova["term"] == term]
        if row.empty:
            raise KeyError(f"{self.response}: no ANOVA term {term!r}; terms are {self.anova['term'].tolist()}")
        return float(row["p"].iloc[0])

    def term(self, term: str) -> pd.Series:
        return self.anova[self.anova["term"] == term].iloc[0]


@dataclass(frozen=True)
class ModelSet:
    """All responses' models; ``skipped`` maps a response without a model to the reason."""

    models: dict
    skipped: dict = field(default_factory=dict)
    ddf: str = "satterthwaite"
    fixed: str = "display * task + video + position"
    levels: Levels | None = None

    def __getitem__(self, response: str) -> ResponseModel:
        return self.models[response]

    def __contains__(self, response: str) -> bool:
        return response in self.models


def fit_responses(trials: pd.DataFrame, *, responses=tuple(RESPONSES), fixed: str | None = None,
                  ddf: str = "satterthwaite", fit: FitFunction | None = None,
                  levels: Levels | None = None) -> ModelSet:
    """Fit the thesis' mixed model to each response of ``trials``.

    Parameters
    ----------
    trials : DataFrame
        ``analysis.scoring.TRIAL_COLUMNS`` (at least ``run``, the factor
        columns and the responses).
    responses : sequence of str
        Columns to model.
    fixed : str, optional
        Fixed part of the model (default: the protocol's, ``levels.fixed``).
    ddf : {"satterthwaite", "kenward-roger"}
        Denominator degrees of freedom of the F tests.
    fit : callable, optional
        ``fit_mixed(data, dv, fixed, subject, *, factors=None)``; default
        :func:`analysis.mixed.fit_mixed`.
    levels : Levels, optional
        The design's levels (default the preset ``thesis2009``'s); a display or task of
        ``trials`` that is not one of them is an :class:`InputError`.

    Returns
    -------
    ModelSet
    """
    levels = levels or Levels.default()
    levels.check(trials)
    fixed = fixed or levels.fixed
    fit = fit or _fit_function()
    models, skipped = {}, {}
    factors = levels.model_factors
    for resp in responses:
        data = trials.dropna(subset=[resp]).copy()
        for col in factors:
            data[col] = data[col].astype(str)
        data[resp] = data[resp].astype(float)
        if data[SUBJECT].nunique() < 2:
            skipped[resp] = f"fewer than 2 runs with a value ({data[SUBJECT].nunique()})"
            continue
        if data[resp].nunique() < 2:
            skipped[resp] = f"constant ({data[resp].iloc[0] if len(data) else 'no values'}): nothing to test"
            continue
        try:
            m = fit(data, resp, fixed, SUBJECT, factors=list(factors))
            anova = m.anova(ddf=ddf).reset_index(drop=True)
            # an extra factor: its LS means and its cross with the display (if the model has the factor)
            extra = tuple(s for f in levels.factor_keys for s in (f, f"display:{f}")
                          if _in_model(fixed, s.split(":")))
            specs = LSMEAN_SPECS + extra + EXTRA_LSMEAN_SPECS.get(resp, ())
            lsm = {spec: m.lsmeans(spec, ddf=ddf).reset_index(drop=True) for spec in specs}
            pairs = {f: m.pairs(f, ddf=ddf).reset_index(drop=True)
                     for f in ("display", "task", *(f for f in levels.factor_keys if _in_model(fixed, [f])))}
            vc = dict(m.variance_components)
        except Exception as exc:  # a report with one response missing beats no report; the note says why
            skipped[resp] = f"model failed: {type(exc).__name__}: {exc}"
            continue
        models[resp] = ResponseModel(response=resp, n=len(data), anova=anova, lsmeans=lsm, pairs=pairs,
                                     variance_components=vc)
    return ModelSet(models=models, skipped=skipped, ddf=ddf, fixed=fixed, levels=levels)


def _in_model(fixed: str, columns) -> bool:
    """Whether every column is a term of the fixed part ``fixed`` (so its LS means exist)."""
    terms = {t.strip() for part in fixed.replace("*", "+").replace(":", "+").split("+") for t in [part]}
    return all(c in terms for c in columns)


def anova_long(models: ModelSet) -> pd.DataFrame:
    """Every response's ANOVA rows: ``response, term, num_df, den_df, F, p, ddf, n`` (``anova.csv``)."""
    parts = [m.anova.assign(response=r, ddf=models.ddf, n=m.n) for r, m in models.models.items()]
    cols = ["response", "term", "num_df", "den_df", "F", "p", "ddf", "n"]
    return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)


def lsmeans_long(models: ModelSet) -> pd.DataFrame:
    """Every response's LS means: ``response, spec, display, task, video, lsmean, se, df, lower, upper``
    (``lsmeans.csv``; the factor columns not in a row's ``spec`` are empty)."""
    keys = list(_levels(models).factor_keys)
    cols = ["response", "spec", "display", "task", *keys, "video", "lsmean", "se", "df", "lower", "upper"]
    parts = []
    for r, m in models.models.items():
        for spec, df in m.lsmeans.items():
            d = df.copy()
            for c in ("display", "task", *keys, "video"):
                if c not in d:
                    d[c] = ""
            parts.append(d.assign(response=r, spec=spec))
    return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)


# --------------------------------------------------------------------------- thesis tables


@dataclass(frozen=True)
class ThesisTable:
    """A table laid out as in the thesis.

    Attributes
    ----------
    key : str
        Short id (``"2.1"``, ``"3.2"``, ``"detection"``, ...).
    title : str
        Caption.
    table : DataFrame
        Display strings, thesis layout (first columns the factor levels).
    values : DataFrame
        The numbers behind ``table`` (unrounded).
    p : float or None
        The p value the thesis quotes with the table.
    p_term : str
        Which ANOVA term ``p`` belongs to.
    """

    key: str
    title: str
    table: pd.DataFrame
    values: pd.DataFrame
    p: float | None = None
    p_term: str = ""


def _levels(models: ModelSet | None) -> Levels:
    return (models.levels if models is not None else None) or Levels.default()


def pairs_long(models: ModelSet) -> pd.DataFrame:
    """Every response's pairwise comparisons of the display and task LS means, Tukey-adjusted
    (``pairs.csv``): ``response, factor, contrast, estimate, se, df, t, p``."""
    cols = ["response", "factor", "contrast", "estimate", "se", "df", "t", "p"]
    parts = [df.assign(response=r, factor=f) for r, m in models.models.items() for f, df in m.pairs.items()]
    return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)


def _ordered(df: pd.DataFrame, cols: list[str], levels: Levels) -> pd.DataFrame:
    orders = {c: levels.order_of(c) for c in cols}
    key = {c: df[c].map({v: i for i, v in enumerate(orders[c])}) for c in cols}
    return df.assign(**{f"_{c}": key[c] for c in cols}).sort_values([f"_{c}" for c in cols]).drop(
        columns=[f"_{c}" for c in cols]).reset_index(drop=True)


def lsmeans_table(models: ModelSet, response: str, spec: str, *, key: str, title: str,
                  p_term: str | None = None) -> ThesisTable:
    """An "LS mean (SE)" table of one response by ``spec`` with the p value of ``p_term``.

    ``spec`` is ``"display"`` or ``"display:task"``; ``p_term`` defaults to
    ``spec`` (the main effect, or the interaction).
    """
    m = models[response]
    lv = _levels(models)
    cols = spec.split(":")
    vals = _ordered(m.lsmeans[spec].copy(), cols, lv)
    label = f"Least Squares Means (Std. Error) of {response_label(response)}"
    out = pd.DataFrame({
        **{lv.name_of(c): vals[c].map(lv.labels_of(c)) for c in cols},
        label: [fmt_est(a, b) for a, b in zip(vals["lsmean"], vals["se"])],
    })
    term = p_term or spec
    return ThesisTable(key=key, title=title, table=out, values=vals, p=m.p(term), p_term=term)


def thesis_lsmeans_tables(models: ModelSet) -> list[ThesisTable]:
    """Tables 2.1, 2.2, 3.2, 3.3 (those whose response has a model)."""
    specs = [
        ("2.1", "false_positives", "display", "Table 2.1: False positives by display method."),
        ("2.2", "miscounted_tones", "display", "Table 2.2: Miscounted tones by display method."),
        ("3.2", "tone_confidence", "display:task",
         "Table 3.2: Tone-count confidence (0 = most confident, 4 = least) by display method and "
         "secondary task; p of the interaction."),
        ("3.3", "tone_confidence", "display",
         "Table 3.3: Tone-count confidence (0 = most confident, 4 = least) by display method."),
    ]
    return [lsmeans_table(models, r, s, key=k, title=t) for k, r, s, t in specs if r in models]


def factor_lsmeans_tables(models: ModelSet) -> list[ThesisTable]:
    """Per extra factor of the protocol and modelled response: the factor's LS means (SE) with its p value."""
    lv = _levels(models)
    return [lsmeans_table(models, r, f.key, key=f"{f.key}:{r}",
                          title=f"{RESPONSES.get(r, r)} by {f.label.lower()}; p of {f.key}")
            for f in lv.factors for r, m in models.models.items() if f.key in m.lsmeans]


def main_effects_table(models: ModelSet) -> pd.DataFrame:
    """One row per modelled response: display and task LS means (SE) and the p values of
    display, task, display:task and video (the "what mattered" overview).

    Columns: ``response``, one per display level (its label), ``p display``, one per task level,
    ``p task, p display:task, p video, p position`` (thesis: Combined, Side-By-Side, ..., Two Tone,
    Single Tone).
    """
    rows = []
    levels = _levels(models)
    for r, m in models.models.items():
        d = m.lsmeans["display"].set_index("display")
        t = m.lsmeans["task"].set_index("task")
        row = {"response": response_label(r)}
        for lv in levels.display_order:
            row[levels.display_labels[lv]] = fmt_est(d.loc[lv, "lsmean"], d.loc[lv, "se"]) if lv in d.index else ""
        row["p display"] = fmt_p(m.p("display"))
        for lv in levels.task_order:
            row[levels.task_labels[lv]] = fmt_est(t.loc[lv, "lsmean"], t.loc[lv, "se"]) if lv in t.index else ""
        row["p task"] = fmt_p(m.p("task"))
        for f in levels.factors:
            e = m.lsmeans[f.key].set_index(f.key) if f.key in m.lsmeans else None
            for key in f.level_keys:
                row[f.level(key).label] = fmt_est(e.loc[key, "lsmean"], e.loc[key, "se"]) \
                    if e is not None and key in e.index else ""
            row[f"p {f.key}"] = fmt_p(m.p(f.key)) if f.key in set(m.anova["term"]) else "n/a"
        for term in ("display:task", "video", "position"):
            row[f"p {term}"] = fmt_p(m.p(term)) if term in set(m.anova["term"]) else "n/a"
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- detection


def detection_overall(trials: pd.DataFrame, detections: pd.DataFrame, per_target: pd.DataFrame) -> dict:
    """Overall detection figures.

    Returns a dict: ``targets_shown`` (target showings), ``hits``,
    ``rate`` (hits / showings), ``person_rate``, ``circle_rate`` and ``KIND_rate`` for every other
    kind of ``detections``, ``regularly_missed`` (list of ``video/target_id``) and
    ``rate_without_regularly_missed`` (the thesis' "only 2 % of the rest of
    the possible objects were missed").
    """
    shown = len(detections)
    hits = int(detections["hit"].sum()) if shown else 0
    out = {"targets_shown": shown, "hits": hits, "rate": hits / shown if shown else float("nan")}
    for kind in dict.fromkeys(("person", "circle", *detections["kind"].astype(str))):
        d = detections[detections["kind"] == kind]
        out[f"{kind}_rate"] = float(d["hit"].mean()) if len(d) else float("nan")
    missed = per_target[per_target["regularly_missed"].to_numpy(dtype=bool)]
    out["regularly_missed"] = [f"{v}/{t}" for v, t in zip(missed["video"], missed["target_id"])]
    keys = set(zip(missed["video"], missed["target_id"]))
    keep = np.array([(v, t) not in keys for v, t in zip(detections["video"], detections["target_id"])], dtype=bool)
    rest = detections[keep]
    out["rate_without_regularly_missed"] = float(rest["hit"].mean()) if len(rest) else float("nan")
    return out


def detection_by_kind(trials: pd.DataFrame, detections: pd.DataFrame, targets, *,
                      levels: Levels | None = None) -> pd.DataFrame:
    """Hits, misses, reaction times and false positives per target kind (``kinds.csv``).

    Parameters
    ----------
    trials, detections : DataFrame
        ``trials.csv`` (with ``KIND_false_positives`` per kind) and ``detections.csv``.
    targets : wisar_common.formats.protocol_screens.Targets
        The sessions' protocol's kinds (one row each, in its order, with its ``name``), after them any
        other kind of ``detections`` (none: the scorer refuses a kind the protocol does not declare).
    levels : Levels, optional

    Returns
    -------
    DataFrame
        ``kind, name, target_showings, hits, misses, rate, rate_<display>`` (per display level in table
        order), ``mean_latency_s, median_latency_s`` (seconds from the target entering view to the press
        that hit it, over the hits), ``false_positives`` (presses of the kind's keys that hit nothing)
        and ``false_positives_per_trial``.
    """
    levels = levels or Levels.default()
    names = {k.kind: k.name for k in targets.kinds}
    rows = []
    for kind in dict.fromkeys((*targets.kind_names, *detections["kind"].astype(str))):
        d = detections[detections["kind"] == kind]
        hit = d[d["hit"].astype(bool)]
        col = f"{kind}_false_positives"
        fp = trials[col].astype(float) if col in trials else pd.Series(dtype=float)
        row = {"kind": kind, "name": names.get(kind, kind), "target_showings": len(d), "hits": len(hit),
               "misses": len(d) - len(hit), "rate": float(d["hit"].mean()) if len(d) else float("nan")}
        for disp in levels.display_order:
            g = d[d["display"] == disp]
            row[f"rate_{disp}"] = float(g["hit"].mean()) if len(g) else float("nan")
        row.update(mean_latency_s=float(hit["latency_s"].mean()) if len(hit) else float("nan"),
                   median_latency_s=float(hit["latency_s"].median()) if len(hit) else float("nan"),
                   false_positives=int(fp.sum()) if len(fp) else 0,
                   false_positives_per_trial=float(fp.mean()) if len(fp) else float("nan"))
        rows.append(row)
    cols = ["kind", "name", "target_showings", "hits", "misses", "rate", *[f"rate_{d}" for d in levels.display_order],
            "mean_latency_s", "median_latency_s", "false_positives", "false_positives_per_trial"]
    return pd.DataFrame(rows, columns=cols)


def detection_per_video(detections: pd.DataFrame, models: ModelSet | None = None, *,
                        levels: Levels | None = None) -> pd.DataFrame:
    """Observed detection rate per study video, overall and by display, with its LS mean.

    Columns: ``video, number, targets`` (targets in the video), ``trials``
    (runs that watched it), ``target_showings`` (targets x trials: the rows of
    ``detections`` for the video), ``hits`` (target showings detected), ``rate``
    (hits / target showings), ``rate_<display>`` per display level in table order
    (thesis: ``rate_combined, rate_side_by_side``; observed proportions) and, when
    ``models`` has the detection-rate model, ``lsmean, se`` (LS mean of the
    per-trial detection rate for the video).
    """
    levels = levels or _levels(models)
    rows = []
    for (video, number), g in detections.groupby(["video", "number"], sort=False):
        row = {"video": video, "number": int(number), "targets": g["target_id"].nunique(),
               "trials": g["run"].nunique(), "target_showings": len(g), "hits": int(g["hit"].sum()),
               "rate": float(g["hit"].mean())}
        for disp in levels.display_order:
            d = g[g["display"] == disp]
            row[f"rate_{disp}"] = float(d["hit"].mean()) if len(d) else float("nan")
        rows.append(row)
    cols = (["video", "number", "targets", "trials", "target_showings", "hits", "rate"]
            + [f"rate_{d}" for d in levels.display_order])
    out = pd.DataFrame(rows, columns=cols).sort_values("number").reset_index(drop=True)
    if models is not None and "detection_rate" in models and "video" in models["detection_rate"].lsmeans:
        v = models["detection_rate"].lsmeans["video"].assign(video=lambda d: d["video"].astype(str))
        out = out.merge(v[["video", "lsmean", "se"]], on="video", how="left")
    return out


def detection_per_target(detections: pd.DataFrame, *, missed_below: float = 0.5,
                         levels: Levels | None = None) -> pd.DataFrame:
    """Detection of each target by display; which targets are "regularly missed" (Figs. 3.3/3.4).

    A target is *regularly missed* when its detection rate is below
    ``missed_below`` under **each** display method that showed it (the
    thesis: "two objects that were regularly missed when viewed with both
    methods").

    Columns: ``video, number, target_id, kind, variant, detectable_in,
    in_view_s, showings, hits, rate``, ``rate_<display>`` per display level (thesis:
    ``rate_combined, rate_side_by_side``), ``mean_latency_s, regularly_missed``.
    """
    levels = levels or Levels.default()
    rows = []
    for (video, number, tid), g in detections.groupby(["video", "number", "target_id"], sort=False):
        row = {"video": video, "number": int(number), "target_id": tid, "kind": g["kind"].iloc[0],
               "variant": g["variant"].iloc[0], "detectable_in": g["detectable_in"].iloc[0],
               "in_view_s": float(g["in_view_s"].iloc[0]), "showings": len(g), "hits": int(g["hit"].sum()),
               "rate": float(g["hit"].mean())}
        rates = []
        for disp in levels.display_order:
            d = g[g["display"] == disp]
            row[f"rate_{disp}"] = float(d["hit"].mean()) if len(d) else float("nan")
            if len(d):
                rates.append(row[f"rate_{disp}"])
        row["mean_latency_s"] = float(g["latency_s"].mean()) if g["hit"].any() else float("nan")
        row["regularly_missed"] = bool(rates) and all(r < missed_below for r in rates)
        rows.append(row)
    cols = ["video", "number", "target_id", "kind", "variant", "detectable_in", "in_view_s", "showings", "hits",
            "rate", *[f"rate_{d}" for d in levels.display_order], "mean_latency_s", "regularly_missed"]
    return pd.DataFrame(rows, columns=cols).sort_values(["number", "target_id"]).reset_index(drop=True)


# --------------------------------------------------------------------------- questionnaires


def answer_percentages(questionnaire: pd.DataFrame, form: str, item: str,
                       options: tuple[str, ...] = ()) -> pd.DataFrame:
    """Percent of the participants who answered ``form`` item ``item`` choosing each option.

    Rows follow ``options`` (shown with 0 % when nobody chose them), then any
    other answer given. A participant counts once: their last answer to the item.

    Columns: ``Response, Count, Percent`` (percent of those who answered, 0-100).
    """
    q = questionnaire[(questionnaire["form"] == form) & (questionnaire["item"].astype(str) == str(item))]
    q = q.sort_values("t_s", kind="stable").groupby("run").tail(1)
    q = q[q["answer"].astype(str).str.strip() != ""]
    counts = q["answer"].astype(str).str.strip().value_counts()
    order = list(options) + [a for a in counts.index if a not in options]
    n = int(counts.sum())
    return pd.DataFrame({"Response": order, "Count": [int(counts.get(a, 0)) for a in order],
                         "Percent": [100.0 * counts.get(a, 0) / n if n else float("nan") for a in order]})


def followup_tables(questionnaire: pd.DataFrame, protocol: Protocol | None = None) -> list[ThesisTable]:
    """A table of answer percentages for each questionnaire item that names one (``table``, ``table_title``
    in the protocol's ``[screens]``; the thesis: follow-up question 1 and Tables 3.4-3.6, items 2-4).

    Rows are the item's options in the order shown (a Likert item: its point numbers), so an option
    nobody chose shows 0 %; answers not among them are appended, so a reworded form still counts.
    ``protocol``: the sessions' (None: the preset ``thesis2009``).
    """
    if protocol is None:
        from stimuli.fusion.modes import read_protocol  # the default design, only when none is given

        protocol = read_protocol()
    out = []
    for q in protocol.screens.questionnaires:
        for item in q.items:
            if not item.table:
                continue
            vals = answer_percentages(questionnaire, q.form, item.key, item.values or item.options)
            shown = vals.assign(Percent=[fmt_percent(p) for p in vals["Percent"]])
            out.append(ThesisTable(key=item.table, title=item.table_title, table=shown, values=vals))
    return out


def fmt_percent(p: float) -> str:
    """Thesis style: 18.75%, 3.125%, 0.0% (up to 3 decimals, no trailing zeros but one)."""
    if p != p:
        return "n/a"
    s = f"{p:.3f}".rstrip("0")
    return (s + "0" if s.endswith(".") else s) + "%"


def pretraining_table(questionnaire: pd.DataFrame) -> pd.DataFrame:
    """Appendix B answers: ``item, Response, Count, Percent`` for every pre-training item."""
    q = questionnaire[questionnaire["form"] == "pre_training"]
    parts = []
    for item in sorted(q["item"].astype(str).unique(), key=lambda s: (len(s), s)):
        t = answer_percentages(questionnaire, "pre_training", item)
        parts.append(t.assign(item=item))
    cols = ["item", "Response", "Count", "Percent"]
    return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)


# --------------------------------------------------------------------------- balance


@dataclass(frozen=True)
class BalanceCheck:
    """Whether the schedules were balanced as Table 3.1 intends (thesis 3.4).

    Attributes
    ----------
    ok : bool
    problems : tuple of str
        One line per departure.
    cells : DataFrame
        Counts per ``video`` (rows) x ``display/task`` (columns).
    per_run : DataFrame
        Counts per ``run`` (rows) x ``display/task`` (columns).
    """

    ok: bool
    problems: tuple
    cells: pd.DataFrame
    per_run: pd.DataFrame


def balance_check(schedule: pd.DataFrame, levels: Levels | None = None) -> BalanceCheck:
    """Check the study schedules: each participant saw every video once and each display x task
    combination ``levels.per_run`` times (twice in the thesis); every video x display x task
    combination was seen equally often.

    ``schedule`` has one row per run x study trial with ``run, video, display, task``
    (``analysis.scoring.ScoringResult.schedule``). A display or task that is not a level of the
    protocol is an :class:`InputError` (never left out of the counts).
    """
    levels = levels or Levels.default()
    levels.check(schedule)
    cols = ["display", "task", *levels.factor_keys]
    labels = [levels.labels_of(c) for c in cols]
    s = schedule.assign(condition=[" / ".join(lab[v] for lab, v in zip(labels, vals))
                                   for vals in zip(*(schedule[c] for c in cols))])
    conds = [" / ".join(lab[v] for lab, v in zip(labels, vals))
             for vals in product(*(levels.order_of(c) for c in cols))]
    cells = pd.crosstab(s["video"], s["condition"]).reindex(columns=conds, fill_value=0)
    per_run = pd.crosstab(s["run"], s["condition"]).reindex(columns=conds, fill_value=0)
    problems = []
    bad_runs = per_run.index[(per_run != levels.per_run).any(axis=1)].tolist()
    times = {1: "once", 2: "twice"}.get(levels.per_run, f"{levels.per_run} times")
    if bad_runs:
        problems.append(f"runs without each {' x '.join(cols)} combination exactly {times}: {bad_runs}")
    n_videos = s["video"].nunique()
    per_video = s.groupby("run")["video"].agg(["nunique", "size"])
    bad = per_video.index[(per_video["nunique"] != per_video["size"]) | (per_video["size"] != n_videos)].tolist()
    if bad:
        problems.append(f"runs that did not see each of the {n_videos} videos exactly once: {bad}")
    if cells.to_numpy().size and cells.to_numpy().min() != cells.to_numpy().max():
        problems.append(f"video x {' x '.join(cols)} combinations seen unequally often "
                        f"({cells.to_numpy().min()} to {cells.to_numpy().max()} times); the design of protocol "
                        f"{levels.name} balances them over each block of {levels.block_size} consecutive runs")
    return BalanceCheck(ok=not problems, problems=tuple(problems), cells=cells, per_run=per_run)
