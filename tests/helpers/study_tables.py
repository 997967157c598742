"""A synthetic trials table of 32 runs with known effects, and the model fit the table and report tests use.

The data: Table 3.1 schedules, a random participant intercept, and known
display / task / video effects (:func:`synthetic_study`).

The model is ``analysis.mixed.fit_mixed`` once it is in the tree; until then
:func:`standin_fit` (ordinary least squares with the run as a fixed block,
sum-to-zero contrasts, emmeans-style LS means over the full reference grid):
on balanced data its F tests of the within-run terms are those of the
random-intercept model.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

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
