"""analysis.mixed against R: lme4 1.1-31 + lmerTest 3.1-3 + emmeans 1.8.4-1 + pbkrtest 0.5.2.

Every expected number comes from tests/data/r_golden/golden_<name>.json, made by
``Rscript tests/data/r_golden/make_golden.R`` and ``make_golden_factors.R`` (R 4.2.2) from the CSV files next
to it; the R call that produced each table is stored in the JSON (``r_code``).
Tolerance: relative 1e-4, on estimates, SEs, variances, F, df, p.
"""

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.mixed import fit_mixed, parse_fixed

GOLDEN = Path(__file__).parent / "data" / "r_golden"
RTOL = 1e-4

CASES = {
    # golden name: data CSV
    "study_balanced_confidence": "study_balanced.csv",
    "study_balanced_false_positives": "study_balanced.csv",
    "study_missing_confidence": "study_missing.csv",
    "study_missing_false_positives": "study_missing.csv",
    "study_missing_phase": "study_missing.csv",  # video:phase, a 14-column interaction
    "study_missing_covariate": "study_missing.csv",  # display x numeric position
    "ergoStool": "ergoStool.csv",  # nlme::ergoStool
    "sleepstudy": "sleepstudy.csv",  # lme4::sleepstudy
    "boundary": "boundary.csv",  # singular fit: subject variance 0
    "study_singular_detection_rate": "study_singular.csv",  # the study's model at a singular fit (the demo's detection rate)
    # a protocol with an extra factor ([[factors]]): display * task * opacity + video + position (make_golden_factors.R)
    "study_opacity_false_positives": "study_opacity.csv",
    "study_opacity_miscounted_tones": "study_opacity.csv",
}
DDFS = ["satterthwaite", "kenward-roger"]


def _as_list(value):
    # jsonlite writes a length-1 character vector as a plain string
    return [value] if isinstance(value, str) else list(value)


def _load(name):
    golden = json.loads((GOLDEN / f"golden_{name}.json").read_text())
    data = pd.read_csv(GOLDEN / CASES[name])
    return golden, data


_FITS = {}


def _fit(name):
    if name not in _FITS:
        golden, data = _load(name)
        _FITS[name] = (golden, fit_mixed(data, golden["dv"], golden["fixed"], golden["subject"],
                                         factors=_as_list(golden["factors"])))
    return _FITS[name]


def _close(actual, expected, *, atol=1e-12):
    np.testing.assert_allclose(np.asarray(actual, float), np.asarray(expected, float),
                               rtol=RTOL, atol=atol)


@pytest.mark.parametrize("name", list(CASES))
def test_variance_components_and_reml_criterion_match_lme4(name):
    golden, fit = _fit(name)
    assert fit.n_obs == golden["n_obs"] and fit.n_subjects == golden["n_subjects"]
    vc = golden["variance_components"]
    _close(fit.variance_components["residual"], vc["residual"])
    # boundary: lme4 stops at theta ~ 1e-9 (variance ~ 1e-18), we at exactly 0
    _close(fit.variance_components["subject"], vc["subject"], atol=1e-10 * vc["residual"])
    _close(fit.theta, golden["theta"], atol=1e-6)
    # our optimum is at least as good as lme4's (REMLcrit = -2 restricted log lik)
    assert fit.reml_criterion <= golden["reml_criterion"] + 1e-8 * abs(golden["reml_criterion"])


@pytest.mark.parametrize("name", list(CASES))
def test_fixed_effects_match_lmertest_summary(name):
    golden, fit = _fit(name)
    expected = pd.DataFrame(golden["fixed_effects"])
    got = fit.fixed_effects
    # same coefficients in the same order: our "video[v2]:phase[p1_early]" is R's "video2:phase1"
    data = _load(name)[1]

    def r_name(part):
        if "[" not in part:
            return part
        var, level = part[:-1].split("[", 1)
        levels = sorted(data[var].unique().tolist())
        return var + str([str(v) for v in levels].index(level) + 1)

    assert [":".join(map(r_name, n.split(":"))) for n in got["name"]] == list(expected["name"])
    for col in ["estimate", "se", "df", "t", "p"]:
        _close(got[col], expected[col])


@pytest.mark.parametrize("ddf", DDFS)
@pytest.mark.parametrize("name", list(CASES))
def test_type3_anova_matches_lmertest(name, ddf):
    golden, fit = _fit(name)
    expected = pd.DataFrame(golden["anova"][ddf])
    got = fit.anova(ddf=ddf)
    assert list(got.columns) == ["term", "num_df", "den_df", "F", "p"]
    assert list(got["term"]) == list(expected["term"])
    assert list(got["num_df"]) == list(expected["num_df"])
    for col in ["den_df", "F", "p"]:
        _close(got[col], expected[col])


def _lsmean_cases():
    out = []
    for name in CASES:
        golden = json.loads((GOLDEN / f"golden_{name}.json").read_text())
        for spec in golden["lsmeans"] or {}:
            out.extend((name, spec, ddf) for ddf in DDFS)
    return out


@pytest.mark.parametrize("name,spec,ddf", _lsmean_cases())
def test_lsmeans_match_emmeans(name, spec, ddf):
    golden, fit = _fit(name)
    facs = spec.split(":")
    expected = pd.DataFrame(golden["lsmeans"][spec][ddf])
    got = fit.lsmeans(spec, ddf=ddf)
    assert list(got.columns) == facs + ["lsmean", "se", "df", "lower", "upper"]
    for f in facs:
        got[f] = got[f].astype(str)
        expected[f] = expected[f].astype(str)
    merged = got.merge(expected, on=facs, suffixes=("", "_r"), validate="one_to_one")
    assert len(merged) == len(expected) == len(got)
    for col in ["lsmean", "se", "df", "lower", "upper"]:
        _close(merged[col], merged[col + "_r"])


def _pair_cases():
    out = []
    for name in CASES:
        golden = json.loads((GOLDEN / f"golden_{name}.json").read_text())
        for spec in golden["pairs"] or {}:
            # Tukey over the 8 videos' 28 pairs takes about half a second a case: full suite only
            out.extend(pytest.param(name, spec, ddf, marks=pytest.mark.slow) if spec == "video" else (name, spec, ddf)
                       for ddf in DDFS)
    return out


@pytest.mark.parametrize("name,spec,ddf", _pair_cases())
def test_pairs_match_emmeans_including_tukey_for_more_than_two_means(name, spec, ddf):
    golden, fit = _fit(name)
    expected = pd.DataFrame(golden["pairs"][spec][ddf])
    got = fit.pairs(spec, ddf=ddf)
    assert len(got) == len(expected)
    # emmeans orders cells with the first factor fastest, we (like SAS and the
    # thesis' tables) slowest: for two-factor specs some pairs are reversed.
    sign = []
    for contrast in got["contrast"]:
        a, b = contrast.split(" - ")
        if f"{a} - {b}" in set(expected["contrast"]):
            sign.append(1.0)
        else:
            assert f"{b} - {a}" in set(expected["contrast"]), contrast
            sign.append(-1.0)
    sign = np.array(sign)
    if spec.count(":") == 0:
        assert list(got["contrast"]) == list(expected["contrast"])
    matched = expected.set_index("contrast").loc[
        [c if s > 0 else " - ".join(reversed(c.split(" - "))) for c, s in zip(got["contrast"], sign)]]
    for col in ["estimate", "t"]:
        _close(sign * got[col].to_numpy(), matched[col])
    for col in ["se", "df", "p"]:
        _close(got[col], matched[col])


def test_ergostool_type_effect_is_the_published_F_22_36_on_3_and_24_df():
    # Pinheiro & Bates (2000), Mixed-Effects Models in S and S-PLUS, ergoStool: F = 22.36 on 3, 24
    _, fit = _fit("ergoStool")
    for ddf in DDFS:
        row = fit.anova(ddf=ddf).set_index("term").loc["Type"]
        assert row["num_df"] == 3
        assert round(row["den_df"], 6) == 24
        assert round(row["F"], 2) == 22.36


def test_missing_response_rows_are_dropped_with_a_warning_and_match_r_on_the_rest():
    golden, missing = _load("study_missing_confidence")
    balanced = pd.read_csv(GOLDEN / "study_balanced.csv")
    kept = balanced.merge(missing[["run", "position"]], how="left", indicator=True)["_merge"] == "both"
    data = balanced.copy()
    data.loc[~kept.to_numpy(), "confidence"] = np.nan
    with pytest.warns(UserWarning, match="dropped 13 of 256 rows"):
        fit = fit_mixed(data, "confidence", golden["fixed"], "run", factors=golden["factors"])
    assert fit.n_dropped == 13 and fit.n_obs == 243
    expected = pd.DataFrame(golden["anova"]["satterthwaite"])
    _close(fit.anova()["F"], expected["F"])
    _close(fit.anova()["den_df"], expected["den_df"])


def test_categorical_level_order_sets_the_contrast_direction():
    golden, data = _load("study_balanced_confidence")
    data["display"] = pd.Categorical(data["display"], categories=["side_by_side", "combined"])
    fit = fit_mixed(data, "confidence", golden["fixed"], "run", factors=golden["factors"])
    got = fit.pairs("display")
    expected = golden["pairs"]["display"]["satterthwaite"][0]  # "combined - side_by_side"
    assert list(got["contrast"]) == ["side_by_side - combined"]
    _close(got["estimate"], -expected["estimate"])
    _close(got["p"], expected["p"])
    assert list(fit.lsmeans("display")["display"]) == ["side_by_side", "combined"]


def test_default_factors_are_the_non_numeric_columns():
    golden, data = _load("study_balanced_confidence")
    fit = fit_mixed(data, "confidence", "display * task + position", "run")
    table = fit.anova().set_index("term")
    assert table.loc["position", "num_df"] == 1  # numeric covariate: one slope
    assert table.loc["display", "num_df"] == 1
    with pytest.raises(ValueError, match="'position' is not a factor"):
        fit.lsmeans("position")


def test_holm_and_bonferroni_adjustments_match_statsmodels_multipletests():
    from statsmodels.stats.multitest import multipletests  # imported here: statsmodels imports scipy.stats

    _, fit = _fit("ergoStool")
    raw = fit.pairs("Type", adjust="none")["p"].to_numpy()
    for method in ["holm", "bonferroni"]:
        got = fit.pairs("Type", adjust=method)["p"].to_numpy()
        np.testing.assert_allclose(got, multipletests(raw, method=method)[1], rtol=1e-12)


def test_result_does_not_depend_on_row_order():
    golden, data = _load("study_missing_confidence")
    shuffled = data.sample(frac=1.0, random_state=3).reset_index(drop=True)
    fit = fit_mixed(shuffled, "confidence", golden["fixed"], "run", factors=golden["factors"])
    _close(fit.anova(ddf="kenward-roger")["F"],
           pd.DataFrame(golden["anova"]["kenward-roger"])["F"])


def test_parse_fixed_expands_star_and_orders_terms_like_r():
    assert parse_fixed("display * task + video + position") == [
        ("display",), ("task",), ("video",), ("position",), ("display", "task")]
    assert parse_fixed("a*b*c") == [("a",), ("b",), ("c",), ("a", "b"), ("a", "c"), ("b", "c"),
                                    ("a", "b", "c")]
    assert parse_fixed("a + b + a:b") == [("a",), ("b",), ("a", "b")]


@pytest.mark.parametrize("fixed", ["a - b", "(a + b)^2", "", "a + + b"])
def test_unsupported_formula_syntax_is_a_clear_error(fixed):
    with pytest.raises(ValueError, match="fixed"):
        parse_fixed(fixed)


def test_bad_input_errors_name_the_column():
    _, data = _load("study_balanced_confidence")
    with pytest.raises(ValueError, match="column 'colour' not in data"):
        fit_mixed(data, "confidence", "display + colour", "run")
    with pytest.raises(ValueError, match="column 'nope' not in data"):
        fit_mixed(data, "nope", "display", "run")
    constant = data.assign(display="combined")
    with pytest.raises(ValueError, match="column 'display': a factor needs at least 2 levels"):
        fit_mixed(constant, "confidence", "display + task", "run")
    one_subject = data[data["run"] == 1]
    with pytest.raises(ValueError, match="column 'run' \\(subject\\): need at least 2 subjects"):
        fit_mixed(one_subject, "confidence", "display", "run")
    one_row_each = data.drop_duplicates("run")
    with pytest.raises(ValueError, match="needs more rows than subjects"):
        fit_mixed(one_row_each, "confidence", "display", "run")
    with pytest.raises(ValueError, match="column 'confidence' \\(the response\\): constant"):
        fit_mixed(data.assign(confidence=2.0), "confidence", "display", "run")
    exact = data.assign(confidence=np.where(data["display"] == "combined", 1.0, 3.0))
    with pytest.raises(ValueError, match="fits it exactly"):
        fit_mixed(exact, "confidence", "display", "run")
    with pytest.raises(ValueError, match="needs its lower-order term 'task'"):
        fit_mixed(data, "confidence", "display + display:task", "run")
    with pytest.raises(ValueError, match="column 'display' \\(the response\\): expected numbers"):
        fit_mixed(data, "display", "task", "run")
    confounded = data.assign(copy=data["video"])
    with pytest.raises(ValueError, match="rank"):
        fit_mixed(confounded, "confidence", "video + copy", "run")
    fit = fit_mixed(data, "confidence", "display", "run")
    with pytest.raises(ValueError, match="ddf: expected one of"):
        fit.anova(ddf="containment")
    with pytest.raises(ValueError, match="adjust: expected one of"):
        fit.pairs("display", adjust="scheffe")


def test_fit_is_silent_on_complete_data():
    _, data = _load("study_balanced_confidence")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit = fit_mixed(data, "confidence", "display * task", "run")
    assert fit.n_dropped == 0


@pytest.mark.parametrize("name", ["boundary", "study_singular_detection_rate"])
def test_lsmeans_df_at_a_singular_fit_match_emmeans_to_1e8(name):
    # emmeans' Satterthwaite df (lmer.df = "satterthwaite") comes from lmerTest, which differentiates in
    # theta = sigma_subject / sigma: at theta = 0 every variance depends on theta only through theta^2,
    # so its derivative is 0 and the subject variance drops out; the LS means then have the residual df
    # N - p like the F tests. emmeans' *default* (lmer.df = "kenward-roger") uses pbkrtest's expected
    # information in the variances, where the subject variance does not drop out: on the demo's
    # detection rate that is 109.89 (our kenward-roger LS means give it too).
    golden, fit = _fit(name)
    assert fit.theta == 0.0 and golden["variance_components"]["subject"] < 1e-12
    n_fe = len(golden["fixed_effects"])
    for spec, by_mode in golden["lsmeans"].items():
        facs = spec.split(":")
        kr_want = pd.DataFrame(_as_list_rows(by_mode["kenward-roger"]))
        kr_got = fit.lsmeans(spec, ddf="kenward-roger")
        for frame in (kr_want, kr_got):
            for f in facs:
                frame[f] = frame[f].astype(str)
        kr_want = kr_got[facs].merge(kr_want, on=facs, how="left")
        np.testing.assert_allclose(kr_got["df"], kr_want["df"], rtol=1e-8)
        assert (kr_got["df"] < golden["n_obs"] - n_fe - 1).all()  # the two methods differ here
        facs = spec.split(":")
        want = pd.DataFrame(_as_list_rows(by_mode["satterthwaite"]))
        for f in facs:
            want[f] = want[f].astype(str)
        got = fit.lsmeans(spec)
        for f in facs:
            got[f] = got[f].astype(str)
        want = got[facs].merge(want, on=facs, how="left")  # emmeans varies the first factor fastest
        np.testing.assert_allclose(got["df"], want["df"], rtol=1e-8)
        np.testing.assert_allclose(got["df"], golden["n_obs"] - n_fe, rtol=1e-8)
        np.testing.assert_allclose(got["lsmean"], want["lsmean"], rtol=1e-8)
        np.testing.assert_allclose(got["se"], want["se"], rtol=1e-6)
    for row in golden["anova"]["satterthwaite"]:
        got = fit.anova().set_index("term")
        term = row["term"] if row["term"] in got.index else {"display1:task1": "display:task"}.get(row["term"])
        if term in got.index:
            assert got.loc[term, "den_df"] == pytest.approx(row["den_df"], rel=1e-8)
            assert got.loc[term, "F"] == pytest.approx(row["F"], rel=1e-6)


def _as_list_rows(rows):
    return rows if isinstance(rows, list) else [rows]
