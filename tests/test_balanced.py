"""Closed-form F tests of a balanced design (analysis/balanced.py) against the REML fit and R.

Oracles: ``analysis.mixed.fit_mixed`` (itself checked against lme4 + lmerTest in
tests/test_mixed.py) on the same data, to 1e-8, inside the parameter space and at
the boundary (subject variance 0); and lmerTest's ``anova(type = 3)`` from
tests/data/r_golden/golden_study_balanced_*.json directly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.balanced import balanced_tests
from analysis.mixed import fit_mixed

GOLDEN = Path(__file__).parent / "data" / "r_golden"
FIXED = "display * task + video + position"
FACTORS = ["display", "task", "video", "position"]
TERMS = ["display", "task", "display:task", "video", "position"]


def _assert_same_tests(data, dv, tests):
    fit = fit_mixed(data, dv, FIXED, "run", factors=FACTORS)
    anova = fit.anova().set_index("term")
    for term in TERMS:
        got = tests.ftest(data[dv].to_numpy(), term)
        want = anova.loc[term]
        assert got["F"] == pytest.approx(want["F"], rel=1e-8, abs=1e-12), term
        assert got["den_df"] == pytest.approx(want["den_df"], rel=1e-8), term
        assert got["p"] == pytest.approx(want["p"], rel=1e-8, abs=1e-14), term
        assert got["num_df"] == want["num_df"]
    return fit


@pytest.mark.parametrize("dv", ["confidence", "false_positives"])
def test_closed_form_equals_the_reml_fit_and_lmertest_on_the_balanced_golden_study(dv):
    data = pd.read_csv(GOLDEN / "study_balanced.csv")
    tests = balanced_tests(data, FIXED, "run", factors=FACTORS)
    assert tests is not None
    fit = _assert_same_tests(data, dv, tests)
    assert fit.theta > 0  # inside the parameter space
    golden = json.loads((GOLDEN / f"golden_study_balanced_{dv}.json").read_text())
    for row in golden["anova"]["satterthwaite"]:
        term = {"display1:task1": "display:task"}.get(row["term"], row["term"])
        got = tests.ftest(data[dv].to_numpy(), term)
        assert got["F"] == pytest.approx(row["F"], rel=1e-6)
        assert got["den_df"] == pytest.approx(row["den_df"], rel=1e-6)
        assert got["p"] == pytest.approx(row["p"], rel=1e-6)


@pytest.mark.slow
def test_closed_form_equals_the_reml_fit_at_the_boundary_and_inside_for_simulated_studies():
    from wisar.simulation.fast import draw_study, study_design
    from wisar.simulation.params import load_params
    from wisar.simulation.profiles import ProfileSet, schedule_trials, thesis_like_videos

    videos = thesis_like_videos(duration_s=60.0)
    design = study_design(load_params(), runs=range(1, 13), videos=videos, schedule=schedule_trials(ProfileSet(videos)))
    tests = balanced_tests(design.trials, FIXED, "run", factors=FACTORS)
    assert tests is not None
    seen = set()
    for rep in range(6):
        draws = draw_study(design, np.random.default_rng(rep))
        for dv in ("false_positives", "miscounted_tones", "tone_confidence", "hits"):
            data = design.trials.assign(**{dv: draws[dv]})
            fit = _assert_same_tests(data, dv, tests)
            boundary = bool(tests.ftest(data[dv].to_numpy())["boundary"])
            assert boundary == (fit.theta == 0.0)
            seen.add(boundary)
    assert seen == {True, False}  # both branches were compared


def test_batched_responses_give_the_same_tests_as_one_at_a_time():
    data = pd.read_csv(GOLDEN / "study_balanced.csv")
    tests = balanced_tests(data, FIXED, "run", factors=FACTORS)
    y = data[["confidence", "false_positives"]].to_numpy(float)
    both = tests.ftest(y, "video")
    for j, dv in enumerate(["confidence", "false_positives"]):
        one = tests.ftest(y[:, j], "video")
        assert both["F"][j] == pytest.approx(one["F"], rel=1e-14)


def test_an_unbalanced_or_incomplete_design_has_no_closed_form():
    missing = pd.read_csv(GOLDEN / "study_missing.csv")  # 13 of 256 trials removed
    assert balanced_tests(missing, FIXED, "run", factors=FACTORS) is None
    data = pd.read_csv(GOLDEN / "study_balanced.csv")
    data.loc[3, "video"] = np.nan
    assert balanced_tests(data, FIXED, "run", factors=FACTORS) is None
    # a between-subject covariate breaks the balance
    full = pd.read_csv(GOLDEN / "study_balanced.csv")
    full["age"] = full["run"] % 5
    assert balanced_tests(full, FIXED + " + age", "run", factors=FACTORS) is None


def test_unknown_term_and_wrong_length_are_refused():
    data = pd.read_csv(GOLDEN / "study_balanced.csv")
    tests = balanced_tests(data, FIXED, "run", factors=FACTORS)
    with pytest.raises(ValueError, match="term: expected one of"):
        tests.ftest(data["confidence"].to_numpy(), "colour")
    with pytest.raises(ValueError, match="expected 256 rows"):
        tests.ftest(np.zeros(10))
