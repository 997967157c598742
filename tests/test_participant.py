"""The simulated participant's model: its statistics match its parameters, it is
deterministic, and its parameter file is checked.

Expected values are computed here from the parameters with outside tools
(scipy.special.expit, scipy.stats) rather than from the model's own functions,
and simulated frequencies are compared with them within binomial/Poisson
sampling error (5 standard errors, so a correct model fails about once in
3 million runs).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest
from scipy.special import expit

from wisar_common.errors import InputError
from study.agent_api import FormItem, TrialContext
from tests.helpers.thesis_screens import FOLLOWUP as FOLLOWUP_ITEMS, PRE_TRAINING as PRE_TRAINING_ITEMS
from wisar.simulation.agent import ModelAgent
from wisar.simulation.fast import simulate_trials
from wisar.simulation.model import (AVERAGE_SUBJECT, answer_item, distracted, draw_subject, false_alarm_presses,
                                    plan_trial, target_table, tone_reports)
from wisar.simulation.params import load_params
from wisar.simulation.profiles import ProfileSet, schedule_trials, thesis_like_videos
from wisar.simulation.streams import rng_for

COLUMNS = ["target_id", "kind", "variant", "detectable_in", "frame", "x", "y", "w", "h"]


def targets_csv(specs, *, fps=30.0):
    """Targets CSV rows from (id, kind, detectable_in, first_s, view_s, size_px)."""
    rows = []
    for tid, kind, where, first_s, view_s, size in specs:
        first = int(round(first_s * fps))
        for f in range(first, first + int(round(view_s * fps))):
            rows.append((tid, kind, "v", where, f, 100, 100, size, size))
    return pd.DataFrame(rows, columns=COLUMNS)


@pytest.fixture(scope="module")
def params():
    return load_params()


def within(observed_mean, expected, sd, n, k=5.0):
    return abs(observed_mean - expected) <= k * sd / math.sqrt(n)


# --------------------------------------------------------------------------- parameters file

def test_default_params_load_with_thesis_table_proportions(params):
    assert params.questionnaire.proportions("followup", "2") == (0.1875, 0.3125, 0.03125, 0.28125, 0.1875)
    assert params.false_alarms.per_min_combined / params.false_alarms.per_min_side_by_side == pytest.approx(
        1.8454 / 2.4436, rel=0.01)  # Table 2.1


def test_unknown_key_is_refused_naming_it(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[tones]\nside_by_side_factr = 2.0\n")
    with pytest.raises(InputError, match=r"tones\.side_by_side_factr"):
        load_params(f)


def test_unknown_section_and_item_are_refused(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[tone]\nx = 1\n")
    with pytest.raises(InputError, match=r"unknown section \[tone\]"):
        load_params(f)
    f.write_text("[questionnaire.followup]\n7 = [1.0]\n")
    with pytest.raises(InputError, match=r"questionnaire\.followup\.7"):
        load_params(f)


def test_bad_values_are_refused_with_the_field(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[reported_misses]\nawareness = 1.5\n")
    with pytest.raises(InputError, match=r"reported_misses\.awareness.*0-1.*1\.5"):
        load_params(f)
    f.write_text("[reaction]\nmedian_s = \"fast\"\n")
    with pytest.raises(InputError, match=r"reaction\.median_s' must be a number"):
        load_params(f)
    f.write_text("[questionnaire.followup]\n1 = [0.5, 0.6]\n")
    with pytest.raises(InputError, match=r"sum to 1"):
        load_params(f)
    with pytest.raises(InputError, match="not found"):
        load_params(tmp_path / "missing.toml")


def test_partial_file_overrides_only_its_keys(tmp_path, params):
    f = tmp_path / "p.toml"
    f.write_text("[tones]\nside_by_side_factor = 1.0\n\n[detection.variant_logit]\nblanket = -1.0\n")
    p = load_params(f)
    assert p.tones.side_by_side_factor == 1.0
    assert p.tones.error_prob_two_tone == params.tones.error_prob_two_tone
    assert p.detection.variant_shift("blanket") == -1.0 and p.detection.variant_shift("other") == 0.0
    assert p.reaction == params.reaction


# --------------------------------------------------------------------------- targets

def test_target_table_times_sizes_and_distraction():
    df = targets_csv([("p", "person", "visible", 2.0, 4.0, 12), ("c", "circle", "both", 3.0, 0.5, 20),
                      ("q", "person", "ir", 10.0, 2.0 / 3.0, 9), ("r", "circle", "both", 10.5, 3.0, 9),
                      ("s", "person", "both", 11.0, 3.0, 9)])
    t = target_table(df, fps=30.0)
    row = t.set_index("target_id")
    assert row.loc["p", "enter_s"] == pytest.approx(2.0) and row.loc["p", "view_s"] == pytest.approx(4.0)
    assert row.loc["q", "view_s"] == pytest.approx(20 / 30)
    assert row.loc["c", "size_px"] == pytest.approx(20.0)
    flags = dict(zip(t["target_id"], distracted(t, distractor_max_view_s=1.5)))
    # the brief circle appears while the person is in view: the person is distracted, not the circle
    assert flags["p"] and not flags["c"]
    # r enters while q is in view, and s while r is, but neither newcomer is brief: no distraction
    assert not flags["q"] and not flags["r"] and not flags["s"]


def test_only_the_configured_kinds_distract_and_by_default_only_red_circles():
    # a brief person (Fig. 3.3's) appears while a circle is in view, a brief circle while a person is
    df = targets_csv([("c", "circle", "visible", 1.0, 3.0, 12), ("q", "person", "ir", 2.0, 2.0 / 3.0, 9),
                      ("p", "person", "visible", 10.0, 3.0, 12), ("b", "circle", "both", 11.0, 1.0, 12)])
    t = target_table(df, fps=30.0)
    both = dict(zip(t["target_id"], distracted(t, distractor_max_view_s=1.5, distractor_kinds=("person", "circle"))))
    assert both["c"] and both["p"]
    only_circles = dict(zip(t["target_id"], distracted(t, distractor_max_view_s=1.5, distractor_kinds=("circle",))))
    assert not only_circles["c"] and only_circles["p"]
    assert load_params().detection.distractor_kinds == ("circle",)


# --------------------------------------------------------------------------- detection

def expected_p(params, where, display, task, view_s, size_px, distracted=False):
    """P(detect) written out from the parameter file's documentation."""
    d = params.detection
    logit = getattr(d, f"logit_{where}") + getattr(d, f"{display}_{where}")
    logit += d.size_logit_per_log * math.log(size_px / d.reference_size_px)
    if task == "two_tone":
        logit += d.two_tone_logit
    p = expit(logit) * expit(d.view_slope_per_log * math.log(view_s / d.half_view_s))
    if distracted:
        p *= 1 - d.distraction_prob * (d.distraction_hot_factor if where != "visible" else 1.0)
    return p


@pytest.mark.parametrize("display", ["side_by_side", "combined"])
@pytest.mark.parametrize("where", ["visible", "ir", "both"])
def test_detection_rate_matches_parameters_per_visibility_and_display(params, where, display):
    # short exposures so the rates are far from 1 and the check has power; 40 copies of each
    # target, 8 s apart (no distraction), per simulated trial
    copies = 40
    specs = [(f"a{k}", "person", where, 1.0 + 8 * k, 0.6, 16) for k in range(copies)]
    specs += [(f"b{k}", "circle", where, 5.0 + 8 * k, 1.0, 10) for k in range(copies)]
    table = target_table(targets_csv(specs), fps=30.0)
    n = 40
    hits = {"a": 0, "b": 0}
    for i in range(n):
        plan = plan_trial(table, display=display, task="one_tone", duration_s=8.0 * copies + 10, subject=AVERAGE_SUBJECT,
                          params=params, rng=rng_for(1, i, 99))
        for tid, det in zip(plan.targets["target_id"], plan.targets["detected"]):
            hits[tid[0]] += int(det)
    for name, view_s, size in (("a", 0.6, 16), ("b", 1.0, 10)):
        p = expected_p(params, where, display, "one_tone", round(view_s * 30) / 30, size)
        rate = hits[name] / (n * copies)
        assert within(rate, p, math.sqrt(p * (1 - p)), n * copies), (where, display, name, rate, p)


@pytest.mark.slow
def test_distracted_cold_person_and_short_view_are_the_regular_misses(params):
    # thesis 3.5: the person in view 2/3 s and the cold person with a red circle appearing are missed
    specs = [("short", "person", "both", 1.0, 2.0 / 3.0, 16), ("cold", "person", "visible", 4.0, 6.0, 16),
             ("circle", "circle", "visible", 6.0, 1.5, 16), ("easy", "person", "ir", 14.0, 4.0, 16)]
    table = target_table(targets_csv(specs), fps=30.0)
    n = 1200
    hits = np.zeros(4)
    for i in range(n):
        hits += plan_trial(table, display="combined", task="two_tone", duration_s=20.0, subject=AVERAGE_SUBJECT,
                           params=params, rng=rng_for(2, i, 99)).targets["detected"].to_numpy()
    rate = dict(zip(table["target_id"], hits / n))
    assert rate["short"] < 0.6 and rate["cold"] < 0.6
    assert rate["easy"] > 0.95
    exp_cold = expected_p(params, "visible", "combined", "two_tone", 6.0, 16, distracted=True)
    assert within(rate["cold"], exp_cold, math.sqrt(exp_cold * (1 - exp_cold)), n)


def test_presses_land_inside_the_scoring_window_with_lognormal_median(params):
    copies = 40
    specs = [(f"a{k}", "person", "both", 2.0 + 8 * k, 3.0, 16) for k in range(copies)]
    table = target_table(targets_csv(specs), fps=30.0)
    rts = []
    for i in range(40):
        plan = plan_trial(table, display="combined", task="one_tone", duration_s=8.0 * copies + 10,
                          subject=AVERAGE_SUBJECT, params=params, rng=rng_for(3, i, 99))
        t = plan.targets[plan.targets["detected"]]
        limit = t["leave_s"] + params.reaction.late_limit_s + 1e-9
        assert ((t["enter_s"] < t["press_s"]) & (t["press_s"] <= limit)).all()
        rts.extend(t["press_s"] - t["enter_s"])
    # the truncation at leave + late_limit (3.8 s) removes < 0.1 % of this lognormal: median ~ median_s
    med = np.median(rts)
    r = params.reaction
    se_log_median = 1.2533 * r.log_sd / math.sqrt(len(rts))  # SE of a sample median of a normal
    assert abs(math.log(med / r.median_s)) < 5 * se_log_median
    # and the log-RT spread is log_sd
    assert np.std(np.log(rts)) == pytest.approx(r.log_sd, rel=0.1)


# --------------------------------------------------------------------------- false alarms

def test_false_alarm_rate_per_minute_and_display_ratio(params):
    table = target_table(targets_csv([("a", "person", "both", 10.0, 3.0, 16),
                                      ("c", "circle", "both", 30.0, 3.0, 16)]), fps=30.0)
    clear = params.false_alarms.clear_s
    span = {kind: (row["enter_s"] - clear, row["leave_s"] + clear)
            for kind, row in table.set_index("kind").iterrows()}
    n, minutes = 300, 2.5
    per_min = {}
    for display in ("side_by_side", "combined"):
        total = 0
        for i in range(n):
            times, keys = false_alarm_presses(table, display=display, task="one_tone", duration_s=60.0 * minutes,
                                              subject=AVERAGE_SUBJECT, params=params, rng=rng_for(4, i, 99))
            total += len(times)
            for t, k in zip(times, keys):
                lo, hi = span["person" if k == "z" else "circle"]
                assert not lo <= t <= hi  # never where the scorer could take it for a hit
        lam = getattr(params.false_alarms, f"per_min_{display}") * minutes  # mean per video
        # negative binomial: Poisson given the trial's gamma factor (coefficient of variation trial_cv)
        sd = math.sqrt(lam + (lam * params.false_alarms.trial_cv) ** 2)
        assert within(total / n, lam, sd, n)
        per_min[display] = total / n / minutes
    assert per_min["combined"] < per_min["side_by_side"]


@pytest.mark.slow
def test_false_alarm_counts_are_over_dispersed_as_set(params):
    table = target_table(targets_csv([("a", "person", "both", 10.0, 3.0, 16)]), fps=30.0)
    counts = np.array([len(false_alarm_presses(table, display="side_by_side", task="one_tone", duration_s=60.0,
                                               subject=AVERAGE_SUBJECT, params=params, rng=rng_for(8, i, 99))[0])
                       for i in range(3000)])
    lam, cv = params.false_alarms.per_min_side_by_side, params.false_alarms.trial_cv
    # negative binomial variance lam + (cv lam)^2; the sample variance of 3000 draws is within ~10 %
    assert np.var(counts) == pytest.approx(lam + (cv * lam) ** 2, rel=0.2)
    assert np.var(counts) > 2 * lam  # far from Poisson


# --------------------------------------------------------------------------- tones

@pytest.mark.slow
def test_tone_errors_rise_with_two_tone_task_and_side_by_side(params):
    n = 2000
    presented = {"high": 4, "low": 3}
    err = {}
    for display in ("side_by_side", "combined"):
        for task in ("one_tone", "two_tone"):
            pres = presented if task == "two_tone" else {"high": 7}
            e = m = 0
            for i in range(n):
                out = tone_reports(pres, display=display, task=task, subject=AVERAGE_SUBJECT, params=params,
                                   rng=rng_for(5, i, 99))
                e += out.errors
                m += out.miscounted
                assert (out.reported.keys() == {"high", "low"}) == (task == "two_tone")
            err[display, task] = (e / (7 * n), m / n)
    t = params.tones
    shape, scale = 1 / t.trial_cv ** 2, t.trial_cv ** 2  # the per-trial gamma factor, mean 1
    for (display, task), (rate, _) in err.items():
        p = getattr(t, f"error_prob_{task}") * (t.side_by_side_factor if display == "side_by_side" else 1.0)
        # E[min(p m, cap)] for m ~ gamma(shape, scale), written with scipy.stats.gamma:
        # p E[m; m < a] + cap P(m >= a), a = cap / p, and E[m; m < a] = shape scale F_{shape+1}(a)
        from scipy import stats  # imported here, not at collection: scipy.stats takes about 1 s to import

        a = t.max_prob / p
        mean = p * shape * scale * stats.gamma.cdf(a, shape + 1, scale=scale) + t.max_prob * stats.gamma.sf(
            a, shape, scale=scale)
        # per-trial error fraction: binomial given m, plus the spread of p m across trials
        sd_trial = math.sqrt(mean * (1 - mean) / 7 + (p * t.trial_cv) ** 2)
        assert within(rate, mean, sd_trial, n), (display, task, rate, mean)
    for task in ("one_tone", "two_tone"):
        assert err["side_by_side", task][1] > err["combined", task][1]
    for display in ("side_by_side", "combined"):
        assert err[display, "two_tone"][1] > err[display, "one_tone"][1]


def test_tone_report_counts_are_exact_without_errors(params):
    p = dataclasses.replace(params, tones=dataclasses.replace(params.tones, error_prob_one_tone=0.0,
                                                              error_prob_two_tone=0.0))
    out = tone_reports({"high": 5, "low": 2}, display="side_by_side", task="two_tone", subject=AVERAGE_SUBJECT,
                       params=p, rng=rng_for(0, 0, 0))
    assert out.reported == {"high": 5, "low": 2} and out.miscounted == 0 and out.errors == 0


# --------------------------------------------------------------------------- the agent

def trial_context(targets, *, display="combined", task="two_tone", trial=3, phase="study"):
    return TrialContext(phase=phase, trial=trial, training_pass=None if phase == "study" else 1,
                        video_id="v3", number=3, display=display, task=task, fps=30.0, frames=600,
                        targets=targets, tones=({"onset_s": 3.0, "pitch": "high"},)
                        + (({"onset_s": 6.0, "pitch": "low"},) if task == "two_tone" else ()))


def test_agent_is_deterministic_from_seed_and_run(params):
    df = targets_csv([("a", "person", "both", 2.0, 3.0, 16), ("c", "circle", "visible", 8.0, 2.0, 16)])
    ctx = trial_context(df)
    a1, a2 = ModelAgent(params, run=5, seed=7), ModelAgent(params, run=5, seed=7)
    assert a1.plan_video(ctx) == a2.plan_video(ctx)
    assert a1.post_video(ctx, {"high": 6, "low": 5}) == a2.post_video(ctx, {"high": 6, "low": 5})
    for item in PRE_TRAINING_ITEMS + FOLLOWUP_ITEMS:
        assert a1.answer_form(item) == a2.answer_form(item)
    # another run is another participant
    others = [ModelAgent(params, run=r, seed=7).subject for r in range(6, 12)]
    assert all(o != a1.subject for o in others)


@pytest.mark.slow
def test_post_video_answers_are_in_range_and_follow_the_trial(params):
    # a person in view 0.7 s: missed about half the time
    df = targets_csv([("a", "person", "both", 2.0, 0.7, 16)])
    marked = {0: [], 1: []}
    for run in range(300):
        agent = ModelAgent(params, run=run, seed=0)
        ctx = trial_context(df, task="one_tone")
        plan = agent._plan(ctx)
        ans = agent.post_video(ctx, {"high": 6})
        assert ans.low_tones_reported is None
        assert 0 <= ans.marked_all_confidence <= 4 and 0 <= ans.tone_confidence <= 4
        assert ans.missed_reported >= 0
        marked[plan.n_missed].append(ans.marked_all_confidence)
    assert min(len(marked[0]), len(marked[1])) > 80
    # a trial with a missed target leaves the participant less sure (higher = less confident)
    from scipy import stats  # imported here, not at collection: scipy.stats takes about 1 s to import

    t = stats.ttest_ind(marked[1], marked[0], equal_var=False, alternative="greater")
    assert t.pvalue < 1e-3


@pytest.mark.slow
def test_questionnaire_answers_follow_table_3_4_and_item_4_copies_item_2(params):
    item2, item4 = FOLLOWUP_ITEMS[1], FOLLOWUP_ITEMS[3]
    n = 3000
    a2 = [answer_item(item2, seed=0, run=r, params=params).answer for r in range(n)]
    a4 = [answer_item(item4, seed=0, run=r, params=params).answer for r in range(n)]
    observed = np.array([a2.count(o) for o in item2.options])
    expected = np.array(params.questionnaire.proportions("followup", "2")) * n
    from scipy import stats  # imported here, not at collection: scipy.stats takes about 1 s to import

    assert stats.chisquare(observed, expected).pvalue > 1e-4
    same = np.mean([item2.options.index(x) == item4.options.index(y) for x, y in zip(a2, a4)])
    f = params.questionnaire.followup_4_follows_2
    p4 = np.array(params.questionnaire.proportions("followup", "4"))
    p2 = np.array(params.questionnaire.proportions("followup", "2"))
    p_same = f + (1 - f) * float(np.sum(p2 * p4))
    assert within(same, p_same, math.sqrt(p_same * (1 - p_same)), n)


def test_yes_explain_comes_with_text_and_consent_is_agreed(params):
    item1 = PRE_TRAINING_ITEMS[0]
    answers = [answer_item(item1, seed=0, run=r, params=params) for r in range(300)]
    for a in answers:
        assert (a.text != "") == (a.answer == item1.text_option)
    assert any(a.answer == item1.text_option for a in answers)
    consent = FormItem("consent", "1", "Agree?", ("I agree",))
    assert answer_item(consent, seed=0, run=3, params=params).answer == "I agree"


def test_form_with_other_option_count_is_refused(params):
    item = FormItem("followup", "2", "Which?", ("A", "B"))
    with pytest.raises(InputError, match=r"questionnaire\.followup\.2 has 5 proportions"):
        answer_item(item, seed=0, run=0, params=params)


def test_training_repeats_are_geometric_up_to_max(params):
    passes = np.array([draw_subject(params, seed=0, run=r).training_passes for r in range(4000)])
    q = params.training.repeat_prob
    assert passes.min() == 1 and passes.max() <= params.training.max_passes
    assert within(np.mean(passes == 1), 1 - q, math.sqrt(q * (1 - q)), len(passes))
    agent = ModelAgent(params, run=int(np.flatnonzero(passes == 2)[0]), seed=0)
    assert agent.repeat_training(1) and not agent.repeat_training(2)


def test_subject_effects_have_the_set_spread(params):
    subs = [draw_subject(params, seed=0, run=r) for r in range(4000)]
    s = params.subject
    assert np.std([x.detection_logit for x in subs]) == pytest.approx(s.detection_logit_sd, rel=0.06)
    fa = np.array([x.false_alarm_factor for x in subs])
    assert np.mean(fa) == pytest.approx(1.0, abs=5 * np.std(fa) / math.sqrt(len(fa)))
    assert np.std(np.log(fa)) == pytest.approx(s.false_alarm_log_sd, rel=0.06)


# --------------------------------------------------------------------------- a whole simulated study

@pytest.mark.slow
def test_simulated_study_resembles_the_thesis(params):
    videos = thesis_like_videos()
    df = simulate_trials(params, runs=range(200), seed=0, videos=videos, schedule=schedule_trials(ProfileSet(videos)))
    assert len(df) == 200 * 8
    detection = df["hits"].sum() / df["targets"].sum()
    assert 0.86 < detection < 0.93  # thesis: 90 %
    by = df.groupby("display")[["false_positives", "miscounted_tones", "hits"]].mean()
    fp_ratio = by.loc["combined", "false_positives"] / by.loc["side_by_side", "false_positives"]
    tone_ratio = by.loc["combined", "miscounted_tones"] / by.loc["side_by_side", "miscounted_tones"]
    assert 0.6 < fp_ratio < 0.9  # thesis: 25 % fewer
    assert 0.55 < tone_ratio < 0.8  # thesis: 33 % fewer
    # no display difference in detection
    assert abs(by.loc["combined", "hits"] - by.loc["side_by_side", "hits"]) < 0.08
    # every display x task cell twice per participant (Table 3.1 through the real schedule)
    assert (df.groupby(["run", "display", "task"]).size() == 2).all()


def test_a_video_without_targets_gets_only_false_alarms(params):
    empty = pd.DataFrame(columns=COLUMNS)
    table = target_table(empty, fps=30.0)
    plan = plan_trial(table, display="side_by_side", task="two_tone", duration_s=120.0, subject=AVERAGE_SUBJECT,
                      params=params, rng=rng_for(0, 1, 2))
    assert plan.n_detected == 0 and plan.n_missed == 0
    assert len(plan.presses) == len(plan.false_alarm_s)
    assert all(0 < kp.video_t_s < 120.0 for kp in plan.presses)


# --------------------------------------------------------------------------- the parameter file documents every parameter

def test_every_parameter_is_a_key_of_the_shipped_file_and_every_key_a_parameter():
    import tomllib

    from wisar.simulation.params import DEFAULT_PARAMS_PATH, ParticipantParams

    with open(DEFAULT_PARAMS_PATH, "rb") as fh:
        shipped = tomllib.load(fh)
    # levels: the parameters of display / task levels beyond the thesis' ([levels.display.KEY]); none shipped
    sections = {f.name: f for f in dataclasses.fields(ParticipantParams) if f.name != "levels"}
    assert set(shipped) == set(sections)
    loaded = load_params()
    for name in sections:
        fields = {f.name for f in dataclasses.fields(getattr(loaded, name))}
        assert set(shipped[name]) == fields, name


def _toml(tmp_path, text):
    f = tmp_path / "p.toml"
    f.write_text(text)
    return load_params(f)


def test_circle_key_share_is_read_from_the_file(tmp_path, params):
    runs = range(2000)
    circle = {"circle": ("x", "/")}
    keys = [draw_subject(params, seed=3, run=r).key_for("circle", circle) for r in runs]
    share = keys.count("x") / len(keys)
    p = params.subject.circle_key_x_prob
    assert set(keys) == {"x", "/"} and within(share, p, math.sqrt(p * (1 - p)), len(keys))
    always_slash = _toml(tmp_path, "[subject]\ncircle_key_x_prob = 0.0\n")
    assert {draw_subject(always_slash, seed=3, run=r).key_for("circle", circle) for r in runs} == {"/"}
    # a kind with one key is pressed with it whichever key the participant prefers
    assert {draw_subject(always_slash, seed=3, run=r).key_for("person", {"person": ("z",)}) for r in runs} == {"z"}
    # the agent presses the circles with that key
    table = target_table(targets_csv([("c", "circle", "both", 5.0, 3.0, 16)]), fps=30.0)
    subject = draw_subject(always_slash, seed=3, run=1)
    plan = plan_trial(table, display="combined", task="one_tone", duration_s=20.0, subject=subject,
                      params=always_slash, rng=rng_for(1, 1, 1))
    circle_keys = [kp.key for kp in plan.presses if kp.key != "z"]
    assert plan.n_detected == 1 and circle_keys and set(circle_keys) == {"/"}
    with pytest.raises(InputError, match="circle_key_x_prob"):
        _toml(tmp_path, "[subject]\ncircle_key_x_prob = 1.5\n")


def test_min_press_window_is_read_from_the_file_by_the_agent_and_the_fast_path(tmp_path, params):
    from wisar.simulation.fast import study_design
    from wisar.simulation.profiles import VideoProfile

    # enters 1.5 s before the end of a 20-s video, in view 1 s: its press window is 1.45 s
    # (until 0.05 s before the end)
    df = targets_csv([("p", "person", "both", 18.5, 1.0, 16)])
    table = target_table(df, fps=30.0)
    strict = _toml(tmp_path, "[reaction]\nmin_press_window_s = 2.0\n")
    detected = {}
    for name, prm in (("default", params), ("strict", strict)):
        detected[name] = sum(plan_trial(table, display="combined", task="one_tone", duration_s=20.0,
                                        subject=AVERAGE_SUBJECT, params=prm, rng=rng_for(2, i, 1)).n_detected
                             for i in range(50))
    # P(detect) about 0.75 (mostly P(enough time) for 1 s in view): about 37 of 50, SD 3
    assert detected["default"] > 25 and detected["strict"] == 0
    videos = [VideoProfile(f"v{n}", n, 20.0, 30.0, df) for n in range(1, 9)]
    schedule = schedule_trials(ProfileSet(videos))
    assert study_design(params, runs=[1], videos=videos, schedule=schedule).pair_pressable.all()
    assert not study_design(strict, runs=[1], videos=videos, schedule=schedule).pair_pressable.any()


def test_false_alarm_edge_is_read_from_the_file(tmp_path, params):
    table = target_table(targets_csv([]), fps=30.0)
    noisy = "[false_alarms]\nper_min_combined = 30.0\ntrial_cv = 0.0\n"
    wide = _toml(tmp_path, noisy)
    narrow = _toml(tmp_path, noisy + "edge_s = 5.0\n")
    times = {}
    for name, prm in (("wide", wide), ("narrow", narrow)):
        times[name] = np.concatenate([false_alarm_presses(table, display="combined", task="one_tone", duration_s=20.0,
                                                          subject=AVERAGE_SUBJECT, params=prm,
                                                          rng=rng_for(5, i, 1))[0] for i in range(40)])
    assert times["wide"].min() >= params.false_alarms.edge_s and times["wide"].min() < 1.0
    assert times["wide"].max() <= 20.0 - params.false_alarms.edge_s and times["wide"].max() > 19.0
    assert times["narrow"].min() >= 5.0 and times["narrow"].max() <= 15.0


# --------------------------------------------------------------------------- schedules of profiles

def test_a_profile_set_has_a_real_identity_of_its_videos_and_targets():
    import hashlib

    from wisar.simulation.profiles import SchedulableSet
    from study.schedule import make_schedule

    videos = thesis_like_videos(duration_s=20.0)
    a, b = ProfileSet(videos), ProfileSet(thesis_like_videos(duration_s=20.0))
    assert isinstance(a, SchedulableSet)
    assert a.manifest_sha256() == b.manifest_sha256() == hashlib.sha256(a.manifest_text().encode()).hexdigest()
    moved = [dataclasses.replace(v, targets=v.targets.assign(x=v.targets["x"] + (v.number == 3)))
             for v in videos]
    assert ProfileSet(moved).manifest_sha256() != a.manifest_sha256()
    assert ProfileSet(thesis_like_videos(duration_s=21.0)).manifest_sha256() != a.manifest_sha256()
    sched = make_schedule(5, a)
    assert sched["set"] == {"name": "profile", "manifest_sha256": a.manifest_sha256()}
    # the identity is not part of any seed: the trials are those of any set with these videos
    assert sched["trials"] == make_schedule(5, ProfileSet(moved))["trials"]


def test_a_loaded_stimulus_set_is_a_schedulable_set(tmp_path):
    import json

    from stimuli.stimulus_set import load_set
    from wisar.simulation.profiles import SchedulableSet

    videos = [{"id": f"v{n}", "role": "study", "number": n, "visible": f"v{n}_vis.mp4", "ir": f"v{n}_ir.mp4",
               "fps": 30.0, "frames": 600, "targets": f"v{n}.csv"} for n in range(1, 9)]
    videos.append({"id": "t1", "role": "training", "number": None, "visible": "t1_vis.mp4", "ir": "t1_ir.mp4",
                   "fps": 30.0, "frames": 300, "targets": "t1.csv"})
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "s",
                                                        "calibration": "calibration.json", "videos": videos}))
    assert isinstance(load_set(tmp_path), SchedulableSet)


def test_the_lab_builds_the_model_agent_that_the_application_hands_it(params):
    from study.agents import make_agent
    from wisar.cli import build_parser, run_agents
    from wisar_common.errors import InputError

    agent = make_agent("model", run=3, seed=1, factories=run_agents())
    assert isinstance(agent, ModelAgent) and agent.subject == ModelAgent(params, run=3, seed=1).subject
    # `wisar run --agent model` gets the factory from the command line the application builds
    args = build_parser().parse_args(["run", "--run", "3", "--set", "SET", "--agent", "model"])
    built = make_agent(args.agent, run=3, seed=1, factories=args.agent_factories)
    assert built.subject == agent.subject
    # the lab on its own knows only its own agents, and says which
    with pytest.raises(InputError, match="one of human, oracle, got 'model'"):
        make_agent("model", run=3, seed=1)
