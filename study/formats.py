"""Codes of the schedule (``docs/formats.md``, schedule.json).

The session files' columns, statuses and key names are
``wisar_common.formats.session``.
"""

SCHEDULE_FORMAT = "wisar-schedule/1"

#: Display methods (Table 3.1 'S' and 'C').
DISPLAYS = ("side_by_side", "combined")
#: Secondary tasks (Table 3.1 'H' = two tones, 'L' = one tone).
TASKS = ("two_tone", "one_tone")
DISPLAY_CODES = {"S": "side_by_side", "C": "combined"}
TASK_CODES = {"H": "two_tone", "L": "one_tone"}
#: Tone pitches; the one-tone task plays only "high".
PITCHES = ("high", "low")
