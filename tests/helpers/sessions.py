"""Hand-written session folders and the stimulus set they belong to, exactly as docs/formats.md describes them.

The scoring and report tests count hits, misses and tones by hand from these
(schedule.json, session.json, events.csv, responses.csv, questionnaire.csv;
manifest.json and the targets tables, no video files).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pandas as pd

from wisar_common.inputs import sha256_file
from stimuli.stimulus_set import TARGET_COLUMNS
from wisar_common.formats import session as S
from wisar_common.formats.schedule import SCHEDULE_FORMAT

FPS = 10.0
FRAMES = 200
#: Table 3.1 (thesis), row = run % 4, column = video number - 1.
DISPLAY_CODES = {"S": "side_by_side", "C": "combined"}
TASK_CODES = {"H": "two_tone", "L": "one_tone"}
TABLE_3_1 = (("SH", "SL", "CH", "CL", "SH", "SL", "CH", "CL"),
             ("SL", "CH", "CL", "SH", "SL", "CH", "CL", "SH"),
             ("CH", "CL", "SH", "SL", "CH", "CL", "SH", "SL"),
             ("CL", "SH", "SL", "CH", "CL", "SH", "SL", "CH"))

#: Targets of video v1 (frames in view, inclusive), at 10 fps.
V1_TARGETS = {"P1": ("person", 10, 19), "P2": ("person", 50, 59), "C1": ("circle", 30, 39),
              "P3": ("person", 100, 109)}
#: Every other study video: one person and one circle.
OTHER_TARGETS = {"P1": ("person", 20, 39), "C1": ("circle", 120, 139)}


def write_targets(path: Path, targets: dict) -> None:
    rows = []
    for tid, (kind, first, last) in targets.items():
        for f in range(first, last + 1):
            rows.append({"target_id": tid, "kind": kind, "variant": "plain", "detectable_in": "both",
                         "frame": f, "x": 100.0 + f, "y": 50.0, "w": 20.0, "h": 10.0})
    pd.DataFrame(rows, columns=list(TARGET_COLUMNS)).to_csv(path, index=False)


def make_set(root: Path) -> Path:
    """A stimulus set of 8 study videos + 1 training video (manifest, calibration, targets; no video files)."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "calibration.json").write_text(json.dumps({"format": "wisar-calibration/1", "note": "test"}))
    videos = []
    for n in range(1, 9):
        write_targets(root / f"v{n}_targets.csv", V1_TARGETS if n == 1 else OTHER_TARGETS)
        videos.append({"id": f"v{n}", "role": "study", "number": n, "visible": f"v{n}_visible.mp4",
                       "ir": f"v{n}_ir.mp4", "fps": FPS, "frames": FRAMES, "targets": f"v{n}_targets.csv"})
    write_targets(root / "t1_targets.csv", OTHER_TARGETS)
    videos.append({"id": "t1", "role": "training", "number": None, "visible": "t1_visible.mp4",
                   "ir": "t1_ir.mp4", "fps": FPS, "frames": FRAMES, "targets": "t1_targets.csv"})
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "test-set",
                                                    "calibration": "calibration.json", "videos": videos}))
    return root


def _write_csv(path: Path, columns, rows) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in columns})


def make_session(sessions: Path, set_root: Path, run: int, *, order=None, status="completed", trials=None,
                 followup=None) -> Path:
    """Write a session folder as the runner would (docs/formats.md).

    ``trials`` maps a position (1-8) to a dict of optional entries:
    ``attempts``: list of attempts, each a dict with ``presses`` [(frame, key)],
    ``tones`` [pitch], ``ended`` (bool, default True); ``response``: dict of
    post-video answers (``high``, ``low``, ``tone_confidence``,
    ``marked_all_confidence``, ``missed_reported``) or None for no row.
    """
    order = list(order or range(1, 9))
    folder = sessions / f"run-{run:04d}"
    folder.mkdir(parents=True)
    row = run % 4
    sched_trials = []
    for pos, number in enumerate(order, start=1):
        code = TABLE_3_1[row][number - 1]
        sched_trials.append({"position": pos, "video_id": f"v{number}", "number": number, "code": code,
                             "display": DISPLAY_CODES[code[0]], "task": TASK_CODES[code[1]], "tones": []})
    manifest_sha = sha256_file(set_root / "manifest.json")
    (folder / "schedule.json").write_text(json.dumps({
        "format": SCHEDULE_FORMAT, "run": run, "seed": run, "table_row": row,
        "set": {"name": "test-set", "manifest_sha256": manifest_sha}, "tone_config": {},
        "training": [{"index": 1, "video_id": "t1", "display": "combined", "task": "two_tone", "tones": []}],
        "trials": sched_trials}))
    (folder / "session.json").write_text(json.dumps({
        "format": S.SESSION_FORMAT, "run": run, "status": status, "software_version": "0.1.0",
        "started_at": "2026-12-13T19:00:00Z", "ended_at": "2026-12-13T19:30:00Z", "agent": "oracle",
        "clock": "virtual", "audio": "none", "config": {},
        "set": {"name": "test-set", "path": str(set_root), "manifest_sha256": manifest_sha,
                "calibration_sha256": sha256_file(set_root / "calibration.json")},
        "resumes": [], "progress": {"phase": "thanks", "item": ""}}))
    trials = trials or {}
    t = 0.0
    ev = [{"t_s": t, "event": "session_start", "phase": "consent"}]
    # A training trial with a press that must not count in the study.
    ev += [{"t_s": 1.0, "event": "video_start", "phase": "training", "trial": 1, "pass": 1, "attempt": 1,
            "video_id": "t1"},
           {"t_s": 3.0, "event": "key", "phase": "training", "trial": 1, "pass": 1, "attempt": 1,
            "video_id": "t1", "frame": 25, "video_t_s": 2.5, "key": "z"},
           {"t_s": 21.0, "event": "video_end", "phase": "training", "trial": 1, "pass": 1, "attempt": 1,
            "video_id": "t1", "frame": FRAMES - 1}]
    t = 30.0
    resp = []
    for st in sched_trials:
        pos, vid = st["position"], st["video_id"]
        spec = trials.get(pos, {})
        attempts = spec.get("attempts", [{"presses": [], "tones": []}])
        for a, att in enumerate(attempts, start=1):
            base = {"phase": "study", "trial": pos, "attempt": a, "video_id": vid}
            # A key typed into a form before the video: no frame, must be ignored.
            ev.append({**base, "t_s": t, "event": "key", "key": "z"})
            t += 1.0
            t0 = t
            ev.append({**base, "t_s": t0, "event": "video_start", "frame": 0, "video_t_s": 0.0})
            items = [(f / FPS, "key", key) for f, key in att.get("presses", [])]
            items += [(1.0 + 2.0 * i, "tone", p) for i, p in enumerate(att.get("tones", []))]
            for vt, kind, val in sorted(items):
                if kind == "key":
                    ev.append({**base, "t_s": round(t0 + vt, 4), "event": "key", "frame": int(round(vt * FPS)),
                               "video_t_s": vt, "key": val})
                else:
                    ev.append({**base, "t_s": round(t0 + vt, 4), "event": "tone_onset", "frame": int(vt * FPS),
                               "video_t_s": vt, "detail": val})
            if att.get("ended", True):
                ev.append({**base, "t_s": t0 + FRAMES / FPS, "event": "video_end", "frame": FRAMES - 1,
                           "video_t_s": FRAMES / FPS})
                t = t0 + FRAMES / FPS + 1.0
            else:
                ev.append({**base, "t_s": t0 + 5.0, "event": "trial_interrupted"})
                t = t0 + 6.0
        r = spec.get("response", {})
        if r is not None:
            answered = max([a for a, att in enumerate(attempts, start=1) if att.get("ended", True)] or [1])
            resp.append({"run": run, "phase": "study", "trial": pos, "attempt": answered, "video_id": vid,
                         "number": st["number"], "display": st["display"], "task": st["task"],
                         "missed_reported": r.get("missed_reported", 0),
                         "marked_all_confidence": r.get("marked_all_confidence", 1),
                         "high_tones_reported": r.get("high", 0),
                         "low_tones_reported": r.get("low", 0) if st["task"] == "two_tone" else None,
                         "tone_confidence": r.get("tone_confidence", 1), "t_s": t})
        # After a trial, keys typed into the post-video form (no frame): ignored.
        ev.append({"phase": "study", "trial": pos, "attempt": len(attempts), "video_id": vid, "t_s": t,
                   "event": "key", "key": "x"})
        t += 5.0
    ev.append({"t_s": t, "event": "session_end", "phase": "thanks"})
    _write_csv(folder / "events.csv", S.EVENT_COLUMNS, ev)
    _write_csv(folder / "responses.csv", S.RESPONSE_COLUMNS, resp)
    followup = followup or {"1": "No", "2": "Combined was easiest", "3": "Combined was easiest",
                            "4": "Combined was preferred", "5": ""}
    q = [{"run": run, "form": "consent", "item": "1", "answer": "I agree", "text": "", "t_s": 0.5}]
    q += [{"run": run, "form": "pre_training", "item": str(i), "answer": a, "text": "", "t_s": 0.6}
          for i, a in enumerate(["No", "Average", "Novice", "Novice", "Never heard of any of it before this user "
                                 "study.", "I know nobody else's preferences."], start=1)]
    q += [{"run": run, "form": "followup", "item": k, "answer": v, "text": "", "t_s": t} for k, v in followup.items()]
    _write_csv(folder / "questionnaire.csv", S.QUESTIONNAIRE_COLUMNS, q)
    return folder
