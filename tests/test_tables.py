"""Thesis tables (analysis.tables) on a synthetic trials table of 32 runs with known effects.

The data are generated here: Table 3.1 schedules, a random participant
intercept, and known display / task / video effects. On this balanced design
the LS mean of a display level equals the plain mean of that level's trials
(every other factor level has equal weight in both), which is the outside
check of the LS means; the ANOVA must find the large planted effects and not
the absent ones.

The model is ``analysis.mixed.fit_mixed`` once it is in the tree; until then
:func:`standin_fit` (ordinary least squares with the run as a fixed block,
sum-to-zero contrasts, emmeans-style LS means over the full reference grid):
on balanced data its F tests of the within-run terms are those of the
random-intercept model.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analysis import tables as T

TABLE_3_1 = (("SH", "SL", "CH", "CL", "SH", "SL", "CH", "CL"),
             ("SL", "CH", "CL", "SH", "SL", "CH", "CL", "SH"),
             ("CH", "CL", "SH", "SL", "CH", "CL", "SH", "SL"),
             ("CL", "SH", "SL", "CH", "CL", "SH", "SL", "CH"))
DISPLAY = {"S": "side_by_side", "C": "combined"}
TASK = {"H": "two_tone", "L": "one_tone"}


# --------------------------------------------------------------------------- stand-in model


class _StandinFit:
    def __init__(self, data, dv, fixed, subject, factors):
        import statsmodels.formula.api as smf

        self.data, self.dv, self.subject = data, dv, subject
        self.factors = list(factors)
        rhs = fixed
        for f in self.factors:
            rhs = rhs.replace(f, f"C({f}, Sum)")
        self.formula = f"{dv} ~ {rhs} + C({subject}, Sum)"
        self.res = smf.ols(self.formula, data).fit()

    def anova(self, ddf="satterthwaite"):
        import statsmodels.api as sm

        a = sm.stats.anova_lm(self.res, typ=3)
        rows = []
        for term, r in a.iterrows():
            if term in ("Intercept", "Residual") or self.subject in term:
                continue
            name = ":".join(part.split("(")[1].split(",")[0] for part in term.split(":"))
            rows.append({"term": name, "num_df": r["df"], "den_df": self.res.df_resid, "F": r["F"],
                         "p": r["PR(>F)"]})
        return pd.DataFrame(rows)

    def _grid(self):
        import itertools

        levels = {c: sorted(self.data[c].unique()) for c in self.factors + [self.subject]}
        return pd.DataFrame(list(itertools.product(*levels.values())), columns=list(levels))

    def _rows(self, spec):
        from patsy import build_design_matrices

        grid = self._grid()
        X = np.asarray(build_design_matrices([self.res.model.data.design_info], grid)[0])
        cols = spec.split(":")
        keys = grid[cols].astype(str).agg(":".join, axis=1)
        out = {}
        for k in sorted(keys.unique()):
            out[k] = X[(keys == k).to_numpy()].mean(axis=0)
        return cols, out

    def lsmeans(self, spec, **_):
        from scipy import stats

        cols, rows = self._rows(spec)
        beta, cov, df = self.res.params.to_numpy(), self.res.cov_params().to_numpy(), self.res.df_resid
        recs = []
        for k, L in rows.items():
            est, se = float(L @ beta), float(np.sqrt(L @ cov @ L))
            q = stats.t.ppf(0.975, df)
            recs.append({**dict(zip(cols, k.split(":"))), "lsmean": est, "se": se, "df": df,
                         "lower": est - q * se, "upper": est + q * se})
        return pd.DataFrame(recs)

    def pairs(self, factor, **_):
        from scipy import stats

        _, rows = self._rows(factor)
        (a, La), (b, Lb) = list(rows.items())[:2]
        L = La - Lb
        beta, cov, df = self.res.params.to_numpy(), self.res.cov_params().to_numpy(), self.res.df_resid
        est, se = float(L @ beta), float(np.sqrt(L @ cov @ L))
        t = est / se
        return pd.DataFrame([{"contrast": f"{a} - {b}", "estimate": est, "se": se, "df": df, "t": t,
                              "p": 2 * stats.t.sf(abs(t), df)}])

    @property
    def variance_components(self):
        return {"subject": float("nan"), "residual": float(self.res.scale)}


def standin_fit(data, dv, fixed, subject, *, factors=None):
    return _StandinFit(data, dv, fixed, subject, factors or [])


def model_fit():
    """The real fit_mixed when it is in the tree, else the stand-in."""
    try:
        from analysis.mixed import fit_mixed
    except ModuleNotFoundError as exc:
        if exc.name != "analysis.mixed":
            raise
        return standin_fit
    return fit_mixed


# --------------------------------------------------------------------------- synthetic study


def synthetic_study(n_runs=32, seed=7):
    """Trials, detections, questionnaire and schedule of ``n_runs`` Table 3.1 runs.

    Planted effects: false positives 1.2 lower with Combined; miscounted tones 0.5 lower with Combined;
    tone confidence: display x task interaction; detection strongly depends on the video (video 4 and 5's
    target P1 is rarely seen); no display effect on detection.
    """
    rng = np.random.default_rng(seed)
    trials, dets, sched = [], [], []
    video_ease = {n: 0.95 for n in range(1, 9)}
    for run in range(n_runs):
        # Cyclic orders (shift = run // 4): with Table 3.1 this balances position, video and run within
        # every display x task cell, so LS means equal plain means (the oracle of the first test).
        order = [(pos + run // 4) % 8 + 1 for pos in range(8)]
        subj = rng.normal(0, 0.6)
        for pos, number in enumerate(order, start=1):
            code = TABLE_3_1[run % 4][number - 1]
            disp, task = DISPLAY[code[0]], TASK[code[1]]
            comb = disp == "combined"
            fp = max(0.0, round(2.4 - 1.2 * comb + subj + rng.normal(0, 0.7)))
            mis = max(0.0, round(1.35 - 0.5 * comb + 0.3 * (task == "two_tone") + rng.normal(0, 0.4)))
            conf = float(np.clip(round(1.7 + (0.35 if (not comb and task == "one_tone") else 0.0)
                                       - (0.35 if (comb and task == "one_tone") else 0.0)
                                       + subj + rng.normal(0, 0.5)), 0, 4))
            tgts = [("P1", "person"), ("C1", "circle")]
            hits = []
            for tid, kind in tgts:
                p = 0.15 if (number in (4, 5) and tid == "P1") else video_ease[number]
                h = int(rng.random() < p)
                hits.append(h)
                dets.append({"run": run, "video": f"v{number}", "number": number, "position": pos, "display": disp,
                             "task": task, "target_id": tid, "kind": kind, "variant": "plain",
                             "detectable_in": "both", "first_frame": 10, "last_frame": 40, "frames_in_view": 31,
                             "in_view_s": 3.1, "hit": h, "hit_frame": 20.0 if h else np.nan,
                             "hit_video_t_s": 2.0 if h else np.nan, "latency_s": 1.0 if h else np.nan})
            ph, pc = hits
            trials.append({"run": run, "video": f"v{number}", "number": int(number), "position": pos,
                           "display": disp, "task": task, "attempt": 1, "person_targets": 1, "circle_targets": 1,
                           "targets": 2, "person_hits": ph, "person_misses": 1 - ph, "circle_hits": pc,
                           "circle_misses": 1 - pc, "hits": ph + pc, "misses": 2 - ph - pc,
                           "detection_rate": (ph + pc) / 2, "person_false_positives": fp,
                           "circle_false_positives": 0.0, "false_positives": fp, "tones_presented_high": 4,
                           "tones_presented_low": 3 if task == "two_tone" else 0, "tones_reported_high": 4,
                           "tones_reported_low": 3 if task == "two_tone" else np.nan, "miscounted_tones": mis,
                           "marked_all_confidence": float(rng.integers(0, 5)), "tone_confidence": conf,
                           "missed_reported": float(rng.integers(0, 2))})
            sched.append({"run": run, "position": pos, "video": f"v{number}", "number": int(number),
                          "display": disp, "task": task})
    answers = {"1": ["Yes"] * 8 + ["No"] * 24,
               "2": ["Side-By-Side was easiest"] * 6 + ["Side-By-Side was slightly easier"] * 10
               + ["There was no difference"] * 1 + ["Combined was slightly easier"] * 9 + ["Combined was easiest"] * 6,
               "3": ["Side-By-Side was easiest"] * 4 + ["Side-By-Side was slightly easier"] * 7
               + ["Combined was slightly easier"] * 7 + ["Combined was easiest"] * 14,
               "4": ["Side-By-Side was preferred"] * 8 + ["Side-By-Side was slightly preferred"] * 8
               + ["I have no preference"] * 1 + ["Combined was slightly preferred"] * 9
               + ["Combined was preferred"] * 6}
    q = []
    for run in range(n_runs):
        q.append({"run": run, "form": "pre_training", "item": "2", "answer": "Average" if run % 2 else "Expert",
                  "text": "", "t_s": 1.0})
        for item, ans in answers.items():
            q.append({"run": run, "form": "followup", "item": item, "answer": ans[run % len(ans)], "text": "",
                      "t_s": 900.0})
        q.append({"run": run, "form": "followup", "item": "5", "answer": "",
                  "text": "the overlay flickers" if run == 3 else "", "t_s": 901.0})
    return (pd.DataFrame(trials), pd.DataFrame(dets), pd.DataFrame(q), pd.DataFrame(sched))


@pytest.fixture(scope="module")
def study():
    return synthetic_study()


@pytest.fixture(scope="module")
def models(study):
    trials = study[0]
    return T.fit_responses(trials, fit=model_fit())


# --------------------------------------------------------------------------- tests


def test_display_lsmeans_equal_display_means_on_balanced_data(study, models):
    trials = study[0]
    for resp in ("false_positives", "miscounted_tones", "tone_confidence"):
        lsm = models[resp].lsmeans["display"].set_index("display")["lsmean"]
        raw = trials.groupby("display")[resp].mean()
        np.testing.assert_allclose(lsm.sort_index().to_numpy(), raw.sort_index().to_numpy(), rtol=1e-8)
    dt = models["tone_confidence"].lsmeans["display:task"].set_index(["display", "task"])["lsmean"]
    raw = trials.groupby(["display", "task"])["tone_confidence"].mean()
    np.testing.assert_allclose(dt.sort_index().to_numpy(), raw.sort_index().to_numpy(), rtol=1e-8)


def test_planted_effects_are_found_and_absent_ones_not(models):
    assert models["false_positives"].p("display") < 1e-6
    assert models["miscounted_tones"].p("display") < 1e-6
    assert models["detection_rate"].p("video") < 1e-4          # videos 4 and 5 are hard
    assert models["detection_rate"].p("display") > 0.01
    assert models["marked_all_confidence"].p("display") > 0.001  # pure noise


def test_table_2_1_layout_values_and_p_come_from_the_fit(models):
    t = {x.key: x for x in T.thesis_lsmeans_tables(models)}
    assert set(t) == {"2.1", "2.2", "3.2", "3.3"}
    t21 = t["2.1"]
    assert t21.table["Display Method"].tolist() == ["Combined", "Side-By-Side"]
    lsm = models["false_positives"].lsmeans["display"].set_index("display")
    col = "Least Squares Means (Std. Error) of False Positives"
    expect = f"{lsm.loc['combined', 'lsmean']:.4f} ({lsm.loc['combined', 'se']:.4f})"
    assert t21.table[col].iloc[0] == expect
    assert t21.p == models["false_positives"].p("display") and t21.p_term == "display"
    t32 = t["3.2"]
    assert t32.table[["Display Method", "Secondary Task"]].values.tolist() == [
        ["Combined", "Two Tone"], ["Combined", "Single Tone"], ["Side-By-Side", "Two Tone"],
        ["Side-By-Side", "Single Tone"]]
    assert t32.p_term == "display:task" and t32.p == models["tone_confidence"].p("display:task")


def test_anova_and_lsmeans_long_tables_hold_every_response(models):
    a = T.anova_long(models)
    assert set(a["response"]) == set(T.RESPONSES)
    assert {"display", "task", "display:task", "video", "position"} <= set(a["term"])
    lsm = T.lsmeans_long(models)
    assert len(lsm) == len(T.RESPONSES) * (2 + 2 + 4) + 8      # + detection rate by video
    row = lsm[(lsm["response"] == "miscounted_tones") & (lsm["spec"] == "display") & (lsm["display"] == "combined")]
    assert row["lsmean"].iloc[0] == models["miscounted_tones"].lsmeans["display"].set_index("display").loc[
        "combined", "lsmean"]


def test_constant_response_is_skipped_with_a_reason(study):
    trials = study[0].assign(circle_false_positives=0.0)
    ms = T.fit_responses(trials, responses=("circle_false_positives", "false_positives"), fit=model_fit())
    assert "false_positives" in ms and "circle_false_positives" not in ms
    assert "constant" in ms.skipped["circle_false_positives"]


def test_regularly_missed_targets_are_those_missed_under_both_displays(study):
    trials, det, _, _ = study
    pt = T.detection_per_target(det)
    missed = pt[pt["regularly_missed"]]
    assert sorted(zip(missed["video"], missed["target_id"])) == [("v4", "P1"), ("v5", "P1")]
    g = det[(det["video"] == "v4") & (det["target_id"] == "P1") & (det["display"] == "combined")]
    row = pt[(pt["video"] == "v4") & (pt["target_id"] == "P1")].iloc[0]
    assert row["rate_combined"] == pytest.approx(g["hit"].mean()) and row["showings"] == 32
    overall = T.detection_overall(trials, det, pt)
    assert overall["rate"] == pytest.approx(det["hit"].mean())
    rest = det[~(det["video"].isin(["v4", "v5"]) & (det["target_id"] == "P1"))]
    assert overall["rate_without_regularly_missed"] == pytest.approx(rest["hit"].mean())
    pv = T.detection_per_video(det)
    assert pv["number"].tolist() == list(range(1, 9)) and (pv["showings"] == 32).all()
    np.testing.assert_allclose(pv["rate"], det.groupby("number")["hit"].mean().sort_index().to_numpy())


def test_per_video_lsmeans_equal_video_means_on_balanced_data(study, models):
    trials, det = study[0], study[1]
    pv = T.detection_per_video(det, models).set_index("video")
    raw = trials.groupby("video")["detection_rate"].mean()
    np.testing.assert_allclose(pv.loc[raw.index, "lsmean"], raw, rtol=1e-8)
    assert (pv["se"] > 0).all()


def test_followup_percentages_match_counts_in_appendix_c_order(study):
    q = study[2]
    tabs = {t.key: t for t in T.followup_tables(q)}
    t34 = tabs["3.4"].values
    assert t34["Response"].tolist() == list(T.FOLLOWUP_OPTIONS["2"])
    assert t34["Count"].tolist() == [6, 10, 1, 9, 6]
    np.testing.assert_allclose(t34["Percent"], [18.75, 31.25, 3.125, 28.125, 18.75])
    assert tabs["3.4"].table["Percent"].tolist() == ["18.75%", "31.25%", "3.125%", "28.125%", "18.75%"]
    t35 = tabs["3.5"].table                      # "There was no difference": nobody, shown as 0.0%
    assert t35.loc[t35["Response"] == "There was no difference", "Percent"].item() == "0.0%"
    assert tabs["followup-1"].values.set_index("Response")["Percent"].to_dict() == {"Yes": 25.0, "No": 75.0}


def test_unknown_answer_is_appended_and_last_answer_counts():
    q = pd.DataFrame([{"run": 1, "form": "followup", "item": "1", "answer": "Yes", "text": "", "t_s": 1.0},
                      {"run": 1, "form": "followup", "item": "1", "answer": "No", "text": "", "t_s": 2.0},
                      {"run": 2, "form": "followup", "item": "1", "answer": "Maybe", "text": "", "t_s": 1.0}])
    t = T.answer_percentages(q, "followup", "1", T.FOLLOWUP_OPTIONS["1"])
    assert t.values.tolist() == [["Yes", 0, 0.0], ["No", 1, 50.0], ["Maybe", 1, 50.0]]


def test_balance_check_passes_table_3_1_and_names_a_departure(study):
    sched = study[3]
    ok = T.balance_check(sched)
    assert ok.ok and ok.problems == ()
    assert (ok.cells.to_numpy() == 8).all() and (ok.per_run.to_numpy() == 2).all()
    bad = sched.copy()
    i = bad.index[(bad["run"] == 5) & (bad["position"] == 1)][0]
    bad.loc[i, "display"] = "combined" if bad.loc[i, "display"] == "side_by_side" else "side_by_side"
    chk = T.balance_check(bad)
    assert not chk.ok and any("[5]" in p for p in chk.problems)
    assert any("unequally" in p for p in chk.problems)


def test_p_and_estimate_formatting_follows_the_thesis():
    assert T.fmt_est(1.84541, 0.30329) == "1.8454 (0.3033)"
    assert T.fmt_p(0.15163) == "0.1516" and T.fmt_p(3e-7) == "< 0.0001"
    assert T.p_text(0.04171) == "p = 0.0417" and T.p_text(3e-7) == "p < 0.0001"
    assert [T.fmt_percent(x) for x in (18.75, 3.125, 0.0, 100 / 3)] == ["18.75%", "3.125%", "0.0%", "33.333%"]
