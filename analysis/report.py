"""The analysis report: every output file of ``wisar analyze``.

:func:`analyze_study` scores a sessions folder against a stimulus set and
calls :func:`write_outputs`, which fits the models and writes into ``out``::

    trials.csv       one row per run x study trial (analysis.scoring.TRIAL_COLUMNS)
    detections.csv   one row per run x study trial x target (DETECTION_COLUMNS)
    presses.csv      one row per scored marking key press (PRESS_COLUMNS)
    sessions.csv     every session folder found, used or not, and why
    anova.csv        every response's Type III ANOVA rows, with a 'response' column
    lsmeans.csv      every response's LS means by display, task and display x task
    targets.csv      detection per target by display, 'regularly_missed'
    kinds.csv        hits, misses, reaction times and false positives per target kind
    report.md        the report (Markdown, figures linked from figures/)
    report.html      the same report, self-contained (figures embedded as base64 PNG)
    figures/*.png    lsmeans.png, detection_per_video.png, detection_per_target.png, followup.png

The report's numbers come from the same DataFrames that are written as CSV
(nothing is computed twice). The report is built once as a list of blocks
(headings, paragraphs, tables, figures) and rendered to both formats.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import plots, tables as T
from analysis.ddf import DDF_METHODS
from analysis.scoring import ScoringConfig, ScoringResult, score_study
from wisar_common.errors import InputError
from wisar_common.formats.protocol import preset_targets



@dataclass(frozen=True)
class AnalysisOutputs:
    """What :func:`write_outputs` produced.

    Attributes
    ----------
    out : Path
        The output folder.
    files : dict
        Name (``"trials"``, ``"anova"``, ``"report_md"``, ...) -> path.
    models : ModelSet
    tables : dict
        Thesis table key (``"2.1"``, ``"2.2"``, ``"3.2"``, ``"3.3"``,
        ``"3.4"``, ``"3.5"``, ``"3.6"``, ``"followup-1"``) -> ThesisTable.
    detection : dict
        :func:`analysis.tables.detection_overall` plus ``video_F``,
        ``video_num_df``, ``video_den_df``, ``video_p``.
    balance : BalanceCheck
    """

    out: Path
    files: dict
    models: T.ModelSet
    tables: dict
    detection: dict
    balance: T.BalanceCheck
    notes: tuple = field(default_factory=tuple)


# --------------------------------------------------------------------------- blocks and renderers


def _fmt_cell(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        if math.isnan(v):
            return ""
        return f"{v:.4f}"
    return str(v)


# The two table renderers are written by hand: DataFrame.to_markdown needs the
# optional 'tabulate' package (not a dependency), and both formats must show
# the same cell text (_fmt_cell), which DataFrame.to_html's own formatting would not.
def _md_table(df: pd.DataFrame, *, index: bool = False) -> str:
    if index:
        df = df.reset_index()
    cols = [str(c) for c in df.columns]
    esc = lambda s: s.replace("|", "\\|").replace("\n", " ")  # noqa: E731
    lines = ["| " + " | ".join(esc(c) for c in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in df.itertuples(index=False):
        lines.append("| " + " | ".join(esc(_fmt_cell(v)) for v in row) + " |")
    return "\n".join(lines)


def _html_table(df: pd.DataFrame, *, index: bool = False) -> str:
    if index:
        df = df.reset_index()
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt_cell(v))}</td>" for v in row) + "</tr>"
                   for row in df.itertuples(index=False))
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


class _Report:
    """An ordered list of report blocks, rendered to Markdown and to self-contained HTML."""

    def __init__(self) -> None:
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def items(self, lines: list[str]) -> None:
        self.blocks.append(("ul", lines))

    def table(self, df: pd.DataFrame, caption: str = "", *, index: bool = False) -> None:
        self.blocks.append(("table", df, caption, index))

    def figure(self, path: Path, caption: str) -> None:
        self.blocks.append(("fig", Path(path), caption))

    def markdown(self, out_dir: Path) -> str:
        parts = []
        for b in self.blocks:
            if b[0] == "h":
                parts.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                parts.append(b[1])
            elif b[0] == "ul":
                parts.append("\n".join(f"- {x}" for x in b[1]))
            elif b[0] == "table":
                parts.append((f"**{b[2]}**\n\n" if b[2] else "") + _md_table(b[1], index=b[3]))
            elif b[0] == "fig":
                rel = b[1].relative_to(out_dir).as_posix()
                parts.append(f"![{b[2]}]({rel})\n\n*{b[2]}*")
        return "\n\n".join(parts) + "\n"

    def html(self, title: str) -> str:
        parts = []
        for b in self.blocks:
            if b[0] == "h":
                parts.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                parts.append(f"<p>{html.escape(b[1]).replace('**', '')}</p>")
            elif b[0] == "ul":
                parts.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in b[1]) + "</ul>")
            elif b[0] == "table":
                cap = f'<p class="caption">{html.escape(b[2])}</p>' if b[2] else ""
                parts.append(cap + _html_table(b[1], index=b[3]))
            elif b[0] == "fig":
                data = base64.b64encode(b[1].read_bytes()).decode("ascii")
                parts.append(f'<figure><img alt="{html.escape(b[2])}" src="data:image/png;base64,{data}">'
                             f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
        style = ("body{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em;color:#222}"
                 "table{border-collapse:collapse;margin:1em 0;font-size:.9em}td,th{border:1px solid #bbb;"
                 "padding:.25em .5em;text-align:left}td{white-space:nowrap}"
                 "p.caption{font-weight:bold;margin:1.2em 0 .3em}"
                 "img{max-width:100%}figcaption{font-style:italic}")
        return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}"
                f"</title><style>{style}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n")


# --------------------------------------------------------------------------- the report


def _p_sentence(m: T.ResponseModel, term: str) -> str:
    r = m.term(term)
    return f"F({r['num_df']:.0f}, {r['den_df']:.2f}) = {r['F']:.4f}, {T.p_text(r['p'])}"


def _pct(x: float) -> str:
    return "n/a" if x != x else f"{100 * x:.1f} %"


def write_outputs(scoring: ScoringResult, out: str | Path, *, ddf: str = "satterthwaite",
                  fit: T.FitFunction | None = None, set_name: str = "", grace_s: float = 1.0,
                  missed_below: float = 0.5, fusion_note: str = "") -> AnalysisOutputs:
    """Fit the models and write every output file of the analysis into ``out``.

    Parameters
    ----------
    scoring : ScoringResult
        From :func:`analysis.scoring.score_study` (or built from DataFrames
        of the same columns).
    out : path-like
        Output folder (created; files in it are replaced).
    ddf : {"satterthwaite", "kenward-roger"}
        Denominator degrees of freedom of the F and t tests.
    fit : callable, optional
        The mixed-model fit (default :func:`analysis.mixed.fit_mixed`).
    set_name : str
        Stimulus set name for the report's title.
    grace_s : float
        The grace period used in scoring (reported).
    missed_below : float
        Detection-rate threshold under both displays for "regularly missed".
    fusion_note : str
        The combined display's settings (threshold, alpha, hue, flicker) the
        sessions used, named in the report (:func:`fusion_settings_note`).

    Returns
    -------
    AnalysisOutputs
    """
    if ddf not in DDF_METHODS:
        raise InputError(f"--ddf: expected one of {DDF_METHODS}, got {ddf!r}")
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    trials, det = scoring.trials, scoring.detections
    if trials.empty:
        raise InputError(f"no study trial could be scored ({len(scoring.sessions)} session folders, "
                         f"{int(scoring.sessions['used'].sum()) if len(scoring.sessions) else 0} used); "
                         "are the sessions completed? (use --include-incomplete for the others)")
    notes = list(scoring.notes)
    levels = T.Levels.of(scoring.protocol) if getattr(scoring, "protocol", None) is not None else T.Levels.default()
    protocol = getattr(scoring, "protocol", None)
    # the kinds a protocol adds to the thesis' two get their own responses
    models = T.fit_responses(T.with_kind_rates(trials, T.added_kinds(protocol)),
                             responses=(*T.RESPONSES, *T.kind_responses(protocol)), ddf=ddf, fit=fit, levels=levels)
    for r, why in models.skipped.items():
        notes.append(f"{r}: no model ({why})")
    thesis = {t.key: t for t in T.thesis_lsmeans_tables(models)}
    follow = T.followup_tables(scoring.questionnaire, getattr(scoring, "protocol", None))
    thesis.update({t.key: t for t in follow})
    per_target = T.detection_per_target(det, missed_below=missed_below, levels=levels)
    per_video = T.detection_per_video(det, models, levels=levels)
    detection = T.detection_overall(trials, det, per_target)
    by_kind = T.detection_by_kind(trials, det, protocol.targets if protocol is not None else preset_targets(),
                                  levels=levels)
    if "detection_rate" in models and "video" in set(models["detection_rate"].anova["term"]):
        v = models["detection_rate"].term("video")
        detection.update(video_F=float(v["F"]), video_num_df=float(v["num_df"]), video_den_df=float(v["den_df"]),
                         video_p=float(v["p"]))
    balance = T.balance_check(scoring.schedule, levels)

    files = {}

    def csv(name: str, df: pd.DataFrame) -> None:
        path = out / f"{name}.csv"
        df.to_csv(path, index=False)
        files[name] = path

    csv("trials", trials)
    csv("detections", det)
    csv("presses", scoring.presses)
    csv("sessions", scoring.sessions)
    anova = T.anova_long(models)
    lsm = T.lsmeans_long(models)
    csv("anova", anova)
    csv("lsmeans", lsm)
    if len(levels.display_order) > 2 or len(levels.task_order) > 2 or levels.factors:
        csv("pairs", T.pairs_long(models))  # more than two levels or extra factors: which pairs differ (Tukey)
    csv("targets", per_target)
    csv("kinds", by_kind)

    figs = {
        "lsmeans": plots.plot_lsmeans(models, fig_dir / "lsmeans.png"),
        "detection_per_video": plots.plot_detection_per_video(per_video, fig_dir / "detection_per_video.png",
                                                              video_p=detection.get("video_p"), levels=levels),
        "detection_per_target": plots.plot_detection_per_target(per_target, fig_dir / "detection_per_target.png",
                                                                levels=levels),
        "followup": plots.plot_followup(follow, fig_dir / "followup.png"),
        # an extra factor's LS means (a protocol with [[factors]])
        **{f"factor_{f.key}": plots.plot_factor_lsmeans(models, f.key, fig_dir / f"factor_{f.key}.png")
           for f in levels.factors},
    }
    files.update({f"figure_{k}": v for k, v in figs.items()})

    rep = _build_report(scoring, models, thesis, per_video, per_target, detection, balance, figs, notes,
                        set_name=set_name, grace_s=grace_s, missed_below=missed_below, fusion_note=fusion_note,
                        levels=levels, by_kind=by_kind)
    title = f"wisar-fusion study analysis{': ' + set_name if set_name else ''}"
    (out / "report.md").write_text(rep.markdown(out), encoding="utf-8")
    (out / "report.html").write_text(rep.html(title), encoding="utf-8")
    files["report_md"], files["report_html"] = out / "report.md", out / "report.html"
    return AnalysisOutputs(out=out, files=files, models=models, tables=thesis, detection=detection,
                           balance=balance, notes=tuple(notes))


def _build_report(scoring, models, thesis, per_video, per_target, detection, balance, figs, notes, *,
                  set_name, grace_s, missed_below, fusion_note="", levels, by_kind=None) -> _Report:
    from wisar_common import __version__

    rep = _Report()
    s = scoring.sessions
    used = s[s["used"]]
    rep.h(1, f"wisar-fusion study analysis{': ' + set_name if set_name else ''}")
    rep.p(f"Made {_dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} by wisar-fusion "
          f"{__version__}. {len(used)} of {len(s)} sessions used ({len(scoring.trials)} study trials scored). "
          f"Scoring: a press hits a target of its kind in view or that left view less than {grace_s:g} s earlier "
          "(rules: analysis/scoring.py, docs/analysis.md).")
    rep.p(f"Model for every response: mixed-model ANOVA, {models.fixed} fixed, run (participant) as a random "
          f"blocking factor, REML; Type III F tests with {models.ddf.replace('-', ' ').title()} degrees of "
          "freedom; results as least squares means (equal weights over the other factors' levels), "
          "standard errors in parentheses.")
    if scoring.protocol is not None:
        rep.p(f"Design: protocol {scoring.protocol.name} (sha256 {scoring.protocol.sha256[:12]}...), read from the "
              f"sessions' schedule.json; displays {', '.join(levels.display_labels[d] for d in levels.display_order)}; "
              f"tasks {', '.join(levels.task_labels[t] for t in levels.task_order)}"
              + "".join(f"; {f.label.lower()} ({f.key}) {', '.join(x.label for x in f.levels)}" for f in levels.factors)
              + ".")
    if fusion_note:
        rep.p(fusion_note)
    excluded = s[~s["used"]]
    if len(excluded):
        rep.p("Sessions not used:")
        rep.items([f"{f} (run {r}): {why}" for f, r, why in zip(excluded["folder"], excluded["run"],
                                                                 excluded["reason"])])

    rep.h(2, "Main results")
    for key in ("2.1", "2.2"):
        if key in thesis:
            t = thesis[key]
            rep.table(t.table, t.title)
            rep.p(f"Display effect: {_p_sentence(models[_resp(key)], 'display')}.")
            if len(levels.display_order) > 2:
                pairs = models[_resp(key)].pairs["display"]
                rep.table(pairs.assign(p=[T.fmt_p(p) for p in pairs["p"]]),
                          f"Pairwise differences of the display LS means, Tukey-adjusted ({T.RESPONSES[_resp(key)]})")
    rep.figure(figs["lsmeans"], "LS means (+-1 SE) of each response by display method (large markers) and by "
                                "display x secondary task (small markers).")

    rep.h(2, "Primary task: detection")
    d = detection
    others = "".join(f", {kind} {_pct(d[f'{kind}_rate'])}" for kind in
                     (by_kind["kind"] if by_kind is not None else ())
                     if kind not in ("person", "circle") and f"{kind}_rate" in d)
    line = (f"{d['hits']} of {d['targets_shown']} target showings detected ({_pct(d['rate'])}; persons "
            f"{_pct(d['person_rate'])}, red circles {_pct(d['circle_rate'])}{others}).")
    if "video_p" in d:
        line += (f" Video effect on the detection rate: F({d['video_num_df']:.0f}, {d['video_den_df']:.2f}) = "
                 f"{d['video_F']:.4f}, {T.p_text(d['video_p'])}.")
    rep.p(line)
    if "detection_rate" in models:
        m = models["detection_rate"]
        rep.p(f"Detection rate by display: {_p_sentence(m, 'display')}; by secondary task: "
              f"{_p_sentence(m, 'task')}.")
        rep.table(T.lsmeans_table(models, "detection_rate", "display", key="det", title="").table,
                  "Detection rate by display method (LS means)")
    rate_cols = ("rate", *[f"rate_{d}" for d in levels.display_order])
    if by_kind is not None and len(by_kind):
        bk = by_kind.assign(**{c: [_pct(x) for x in by_kind[c]] for c in rate_cols},
                            **{c: ["" if x != x else f"{x:.2f} s" for x in by_kind[c]]
                               for c in ("mean_latency_s", "median_latency_s")},
                            false_positives_per_trial=[f"{x:.3f}" for x in by_kind["false_positives_per_trial"]])
        rep.table(bk.rename(columns={"target_showings": "target showings", "mean_latency_s": "mean reaction time",
                                     "median_latency_s": "median reaction time",
                                     **{f"rate_{d}": levels.display_labels[d] for d in levels.display_order},
                                     "false_positives": "false positives",
                                     "false_positives_per_trial": "false positives per trial"}),
                  "Detection by target kind (kinds.csv; reaction time: from the target entering view to the "
                  "press that hit it)")
        for r in T.kind_responses(scoring.protocol):
            if r in models:
                rep.p(f"{T.response_label(r)} by display: {_p_sentence(models[r], 'display')}; by secondary "
                      f"task: {_p_sentence(models[r], 'task')}.")
    pv = per_video.assign(**{c: [_pct(x) for x in per_video[c]] for c in rate_cols})
    if "lsmean" in pv:
        pv = pv.assign(**{"LS mean (SE)": [T.fmt_est(a, b) for a, b in zip(pv["lsmean"], pv["se"])]}).drop(
            columns=["lsmean", "se"])
    pv = pv.rename(columns={"target_showings": "target showings", "hits": "target showings detected"})
    rep.table(pv, "Detection per video (trials: participants who watched it; target showings: targets x trials; "
                  "observed rates of the target showings detected; LS mean (SE) of the per-trial detection rate)")
    rep.figure(figs["detection_per_video"], "Observed detection rate per video by display method.")
    missed = d["regularly_missed"]
    rep.p(f"Regularly missed targets (detected in fewer than {100 * missed_below:g} % of showings under each "
          f"display method; the thesis' Figs. 3.3 and 3.4): {', '.join(missed) if missed else 'none'}. "
          f"Without them, {_pct(1 - d['rate_without_regularly_missed'])} of the other target showings were "
          "missed.")
    pt = per_target.assign(**{c: [_pct(x) for x in per_target[c]] for c in rate_cols},
                           **{c: ["" if x != x else f"{x:.2f} s" for x in per_target[c]]
                              for c in ("in_view_s", "mean_latency_s")}).drop(columns=["number"])
    rep.table(pt.rename(columns={"in_view_s": "in view", "mean_latency_s": "mean latency",
                                 **{f"rate_{d}": levels.display_labels[d] for d in levels.display_order},
                                 "regularly_missed": "regularly missed"}),
              "Detection per target by display method (targets.csv)")
    rep.figure(figs["detection_per_target"], "Detection per target by display method; red labels: regularly "
                                             "missed.")

    rep.h(2, "Secondary task: tone counting")
    for key in ("3.2", "3.3"):
        if key in thesis:
            t = thesis[key]
            rep.table(t.table, t.title)
            rep.p(f"{t.p_term}: {_p_sentence(models['tone_confidence'], t.p_term)}.")

    for f in levels.factors:
        rep.h(2, f"Factor: {f.label}")
        for t in T.factor_lsmeans_tables(models):
            if t.key.startswith(f"{f.key}:"):
                rep.table(t.table, t.title)
                rep.p(f"{f.key}: {_p_sentence(models[t.key.split(':', 1)[1]], f.key)}.")
        rep.figure(figs[f"factor_{f.key}"], f"LS means (+-1 SE) of each response by {f.label.lower()} (large "
                                            f"markers) and by display x {f.key} (small markers).")

    rep.h(2, "All responses")
    if models.models:
        rep.table(T.main_effects_table(models), "LS means (SE) by display and task, and p values of each term")

    rep.h(2, "Questionnaires")
    for key in ("followup-1", "3.4", "3.5", "3.6"):
        t = thesis[key]
        n = int(t.values["Count"].sum())
        rep.table(t.table, f"{t.title} (n = {n})")
    rep.figure(figs["followup"], "Follow-up answers (percent of participants).")
    q = scoring.questionnaire
    comments = q[q["form"].isin(["pre_training", "followup"]) & (q["text"].astype(str).str.strip() != "")]
    if len(comments):
        rep.table(comments[["run", "form", "item", "answer", "text"]],
                  "Free-text answers (pre-training limitations, follow-up comments)")
    pre = T.pretraining_table(scoring.questionnaire)
    if len(pre):
        rep.table(pre.assign(Percent=[T.fmt_percent(p) for p in pre["Percent"]]),
                  "Pre-training questionnaire (Appendix B)")

    rep.h(2, "Schedule balance")
    times = {1: "once", 2: "twice"}.get(levels.per_run, f"{levels.per_run} times")
    cross = " x ".join(("display", "task", *levels.factor_keys))
    rep.p(f"Balanced: every participant saw each video once and each {cross} combination {times}, and "
          f"every video x {cross} combination was seen equally often." if balance.ok else
          "NOT balanced: " + "; ".join(balance.problems) + ".")
    rep.table(balance.cells, "Showings per video and " + " / ".join(("display", "task", *levels.factor_keys)),
              index=True)

    rep.h(2, "Sessions")
    rep.table(scoring.sessions, "Session folders found")
    if notes:
        rep.h(2, "Notes")
        rep.items(notes)

    rep.h(2, "ANOVA tables")
    for r, m in models.models.items():
        vc = m.variance_components
        rep.table(m.anova, f"{T.response_label(r)} (n = {m.n}; variance components: subject "
                           f"{vc.get('subject', float('nan')):.4f}, residual {vc.get('residual', float('nan')):.4f})")
    rep.p("Files: trials.csv, detections.csv, presses.csv, sessions.csv, targets.csv, kinds.csv, anova.csv, lsmeans.csv, "
          "figures/*.png (columns described in docs/analysis.md).")
    return rep


def _resp(key: str) -> str:
    return {"2.1": "false_positives", "2.2": "miscounted_tones"}[key]


def analyze_study(sessions_dir: str | Path, set_root: str | Path, out: str | Path, *, grace_s: float = 1.0,
                  include_incomplete: bool = False, ddf: str = "satterthwaite",
                  include_timing_failures: bool = False,
                  fit: T.FitFunction | None = None, show_progress: bool = False) -> AnalysisOutputs:
    """Score ``sessions_dir`` against the stimulus set at ``set_root`` and write every output into ``out``.

    This is ``wisar analyze``. See :func:`analysis.scoring.score_study` and :func:`write_outputs`.

    Raises
    ------
    InputError
        Bad input: a session of another set, a missing file or column, no scorable trial.
    """
    from stimuli.stimulus_set import load_set

    if ddf not in DDF_METHODS:
        raise InputError(f"--ddf: expected one of {DDF_METHODS}, got {ddf!r}")
    study_set = load_set(set_root)
    scoring = score_study(sessions_dir, study_set, show_progress=show_progress,
                          config=ScoringConfig(grace_s=grace_s, include_incomplete=include_incomplete,
                                               include_timing_failures=include_timing_failures))
    return write_outputs(scoring, out, ddf=ddf, fit=fit, set_name=study_set.name, grace_s=grace_s,
                         fusion_note=fusion_settings_note(scoring.sessions, study_set, sessions_dir))


def fusion_settings_note(sessions: pd.DataFrame, study_set, sessions_dir: str | Path) -> str:
    """One paragraph naming the combined display's settings: the set's, and any session's that differ.

    Parameters
    ----------
    sessions : DataFrame
        ``ScoringResult.sessions`` (columns ``folder``, ``used``).
    study_set : stimuli.stimulus_set.StimulusSet
    sessions_dir : path-like
        The folder holding the session folders.
    """
    import json

    from stimuli.fusion import FusionSettings

    base = study_set.fusion_settings()
    source = "its manifest" if study_set.fusion is not None else "the thesis values (the manifest sets none)"
    text = (f"Combined display: {base.describe()}, the stimulus set's settings ({source}); "
            f"IR input: {study_set.ir_input_settings().describe()}.")
    other = []
    for folder in sessions.loc[sessions["used"], "folder"] if len(sessions) else []:
        try:
            recorded = json.loads((Path(sessions_dir) / folder / "session.json").read_text()).get("fusion")
        except (OSError, ValueError):
            continue
        if recorded is None:
            continue
        try:
            used = FusionSettings.from_dict(recorded)
        except ValueError:
            other.append(f"{Path(folder).name} (unreadable settings)")
            continue
        if used != base:
            other.append(f"{Path(folder).name} ({used.describe()})")
    if other:
        text += " Sessions run with other settings: " + "; ".join(other) + "."
    return text
