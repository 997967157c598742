"""Report, output files and ``wisar analyze`` (analysis.report, analysis.cli).

The report's numbers are checked against a separate call of the model fit on
the same trials (not against the report's own tables), and the whole command
is run on 32 hand-made session folders (tests/helpers/sessions.py's writer, which
follows docs/formats.md).
"""

from __future__ import annotations

import base64
import re

import numpy as np
import pandas as pd
import pytest

from analysis import tables as T
from analysis.report import write_outputs
from analysis.scoring import DETECTION_COLUMNS, PRESS_COLUMNS, SESSION_COLUMNS, ScoringResult
from wisar.cli import main
from tests.helpers.sessions import make_session, make_set
from tests.helpers.study_tables import model_fit, synthetic_study

pytestmark = pytest.mark.slow  # the 32-session report and the analyze command: seconds each

EXPECTED_FILES = ("trials.csv", "detections.csv", "presses.csv", "sessions.csv", "targets.csv", "anova.csv",
                  "lsmeans.csv", "report.md", "report.html", "figures/lsmeans.png",
                  "figures/detection_per_video.png", "figures/detection_per_target.png", "figures/followup.png")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    trials, det, q, sched = synthetic_study()
    sessions = pd.DataFrame([{"folder": f"run-{r:04d}", "run": r, "status": "completed", "agent": "model",
                              "used": True, "reason": "", "trials_scored": 8} for r in range(32)]
                            + [{"folder": "run-0040", "run": 40, "status": "aborted", "agent": "human",
                                "used": False, "reason": "status aborted (use --include-incomplete to score it)",
                                "trials_scored": 0}], columns=list(SESSION_COLUMNS))
    scoring = ScoringResult(trials=trials, detections=det, presses=pd.DataFrame(columns=list(PRESS_COLUMNS)),
                            questionnaire=q, schedule=sched, sessions=sessions)
    out = tmp_path_factory.mktemp("report")
    outputs = write_outputs(scoring, out, fit=model_fit(), set_name="synthetic-32")
    return trials, out, outputs


def test_every_output_file_is_written(written):
    _, out, outputs = written
    for name in EXPECTED_FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in EXPECTED_FILES:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_numbers_equal_an_independent_fit(written):
    trials, out, _ = written
    fit = model_fit()
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    for resp in ("false_positives", "miscounted_tones"):
        m = fit(trials, resp, T.Levels.default().fixed, "run", factors=list(T.FACTORS))
        lsm = m.lsmeans("display").set_index("display")
        p = m.anova()[lambda a: a["term"] == "display"]["p"].item()
        for disp in ("combined", "side_by_side"):
            cell = f"{lsm.loc[disp, 'lsmean']:.4f} ({lsm.loc[disp, 'se']:.4f})"
            assert cell in md and cell in page
        assert T.p_text(p) in md
    m = fit(trials, "tone_confidence", T.Levels.default().fixed, "run", factors=list(T.FACTORS))
    dt = m.lsmeans("display:task").set_index(["display", "task"])
    row = f"| Combined | Single Tone | {dt.loc[('combined', 'one_tone'), 'lsmean']:.4f} " \
          f"({dt.loc[('combined', 'one_tone'), 'se']:.4f}) |"
    assert row in md
    # anova.csv holds the same F and df as the fit, for every term.
    a = pd.read_csv(out / "anova.csv")
    mine = a[a["response"] == "tone_confidence"].set_index("term")
    ref = m.anova().set_index("term")
    np.testing.assert_allclose(mine.loc[ref.index, ["num_df", "den_df", "F", "p"]].to_numpy(),
                               ref[["num_df", "den_df", "F", "p"]].to_numpy(), rtol=1e-10)
    lsm_csv = pd.read_csv(out / "lsmeans.csv", keep_default_na=False)
    sub = lsm_csv[(lsm_csv["response"] == "tone_confidence") & (lsm_csv["spec"] == "display:task")]
    assert len(sub) == 4
    np.testing.assert_allclose(sub.set_index(["display", "task"]).loc[dt.index, "lsmean"].astype(float),
                               dt["lsmean"], rtol=1e-10)


def test_html_is_self_contained_with_embedded_figures(written):
    _, out, _ = written
    page = (out / "report.html").read_text()
    images = re.findall(r'src="([^"]+)"', page)
    assert len(images) == 4 and all(s.startswith("data:image/png;base64,") for s in images)
    assert base64.b64decode(images[0].split(",", 1)[1])[:4] == b"\x89PNG"
    assert "href=" not in page and "<script" not in page


def test_report_shows_thesis_tables_detection_questionnaires_balance_and_excluded_sessions(written):
    _, out, outputs = written
    md = (out / "report.md").read_text()
    for title in ("Table 2.1", "Table 2.2", "Table 3.2", "Table 3.3", "Table 3.4", "Table 3.5", "Table 3.6",
                  "Follow-up question 1"):
        assert title in md, title
    assert "| Side-By-Side was easiest | 6 | 18.75% |" in md
    assert "Regularly missed targets" in md and "v4/P1, v5/P1" in md
    assert "Balanced: every participant" in md
    assert "run-0040 (run 40): status aborted" in md
    d = outputs.detection
    assert f"{d['hits']} of {d['targets_shown']} target showings" in md
    assert T.p_text(d["video_p"]) in md
    # the per-video table counts target showings (targets x trials): its detected never exceed them
    # (the per-video table: the table by target kind has a 'target showings' column too)
    header = next(line for line in md.splitlines() if "| video |" in line and "| target showings |" in line)
    assert "| trials | target showings | target showings detected |" in header
    cells = [c.strip() for c in header.strip("|").split("|")]
    body = md.splitlines()[md.splitlines().index(header) + 2:][:8]
    for line in body:
        row = dict(zip(cells, (c.strip() for c in line.strip("|").split("|"))))
        assert int(row["target showings"]) == int(row["targets"]) * int(row["trials"])
        assert int(row["target showings detected"]) <= int(row["target showings"])


# --------------------------------------------------------------------------- the command


def _study_sessions(tmp_path, n_runs=32, seed=3):
    """32 completed sessions with random presses around the targets, tones and answers, and an aborted one."""
    set_root = make_set(tmp_path / "set")
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    rng = np.random.default_rng(seed)
    for run in range(n_runs):
        order = [int(x) for x in rng.permutation(8) + 1]
        trials = {}
        for pos, number in enumerate(order, start=1):
            presses = []
            if number != 1 and rng.random() < 0.9:
                presses.append((int(rng.integers(20, 40)), "z"))
            if number != 1 and rng.random() < 0.9:
                presses.append((int(rng.integers(120, 140)), "x" if rng.random() < 0.5 else "/"))
            presses += [(int(rng.integers(60, 110)), "z") for _ in range(int(rng.integers(0, 4)))]
            tones = list(rng.choice(["high", "low"], size=int(rng.integers(3, 8))))
            trials[pos] = {"attempts": [{"presses": presses, "tones": tones}],
                           "response": {"high": int(rng.integers(2, 6)), "low": int(rng.integers(0, 4)),
                                        "tone_confidence": int(rng.integers(0, 5)),
                                        "marked_all_confidence": int(rng.integers(0, 5)),
                                        "missed_reported": int(rng.integers(0, 2))}}
        make_session(sessions, set_root, run, order=order, trials=trials)
    make_session(sessions, set_root, 40, status="aborted")
    return set_root, sessions


def test_wisar_analyze_on_32_sessions_prints_main_table_and_writes_report(tmp_path, capsys):
    set_root, sessions = _study_sessions(tmp_path)
    out = tmp_path / "out"
    rc = main(["analyze", str(sessions), "--set", str(set_root), "--out", str(out), "--grace-s", "0.5"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    for name in EXPECTED_FILES:
        assert (out / name).is_file(), name
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 32 * 8 and sorted(trials["run"].unique()) == list(range(32))
    # The printed table is the fit's display LS means of false positives and miscounted tones.
    m = model_fit()(trials, "false_positives", T.Levels.default().fixed, "run", factors=list(T.FACTORS))
    lsm = m.lsmeans("display").set_index("display")
    combined_line = next(line for line in captured.out.splitlines() if line.startswith("Combined"))
    assert f"{lsm.loc['combined', 'lsmean']:.4f} ({lsm.loc['combined', 'se']:.4f})" in combined_line
    assert "p (display)" in captured.out and f"Report: {out / 'report.html'}" in captured.out
    listed = pd.read_csv(out / "sessions.csv")
    assert listed.set_index("run").loc[40, "used"] == False  # noqa: E712
    assert "run-0040 (run 40): status aborted" in (out / "report.md").read_text()


def test_analyze_help_and_bad_option(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["analyze", "--help"])
    assert exc.value.code == 0 and "--include-incomplete" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["analyze", "s", "--set", "x", "--out", "o", "--grace-s", "-1"])
    assert exc.value.code == 2 and "--grace-s" in capsys.readouterr().err


def test_study_without_targets_or_questionnaires_still_gets_a_report(tmp_path):
    trials, _, q, sched = synthetic_study(n_runs=8)
    scoring = ScoringResult(trials=trials.assign(detection_rate=np.nan),
                            detections=pd.DataFrame(columns=list(DETECTION_COLUMNS)),
                            presses=pd.DataFrame(columns=list(PRESS_COLUMNS)), questionnaire=q.iloc[0:0],
                            schedule=sched, sessions=pd.DataFrame(columns=list(SESSION_COLUMNS)))
    outputs = write_outputs(scoring, tmp_path, fit=model_fit())
    assert outputs.detection["targets_shown"] == 0 and "detection_rate" not in outputs.models
    assert any(n.startswith("detection_rate: no model") for n in outputs.notes)
    md = (tmp_path / "report.md").read_text()
    assert "Table 2.1" in md and "| Yes | 0 |" in md   # follow-up options listed, nobody answered
