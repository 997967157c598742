"""Column names and codes of the session files (``docs/formats.md`` describes them).

The runner writes these files, the simulator writes them through the runner,
and ``analysis.scoring`` reads them: this module is the one place their
columns are named.
"""

SESSION_FORMAT = "wisar-session/1"

#: Keys that mark a target (Appendix A): 'z' person, 'x' or '/' red circle.
PERSON_KEYS = ("z",)
CIRCLE_KEYS = ("x", "/")

#: Session status values in session.json.
STATUSES = ("running", "completed", "aborted", "interrupted")

EVENT_COLUMNS = ("t_s", "event", "phase", "trial", "pass", "attempt", "video_id",
                 "frame", "video_t_s", "key", "detail")
#: Values of the ``event`` column.
EVENTS = ("session_start", "session_resume", "screen", "video_start", "flip", "frame_drop",
          "key", "tone_onset", "video_end", "trial_interrupted", "abort", "session_end",
          # issue 10: presses that acted on nothing, keys that are not marking keys, a trial past the timing limits
          "key_discarded", "key_other", "timing_failed")

RESPONSE_COLUMNS = ("run", "phase", "trial", "pass", "attempt", "video_id", "number", "display", "task",
                    "missed_reported", "marked_all_confidence", "high_tones_reported",
                    "low_tones_reported", "tone_confidence",
                    # the video's presentation timing (study.presentation.trial_timing); t_s stays last
                    "frames_shown", "frames_dropped", "late_max_ms", "timing_ok", "t_s")

QUESTIONNAIRE_COLUMNS = ("run", "form", "item", "answer", "text", "t_s")
#: Values of the ``form`` column.
FORMS = ("consent", "pre_training", "followup")
