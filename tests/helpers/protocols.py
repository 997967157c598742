"""Protocol files and participant parameters shared by the protocol tests (tests/test_protocol*.py, the
power and Future Work tests): test modules import them from here, never from each other."""

from __future__ import annotations

from pathlib import Path

#: The thesis' Future Work study (three displays x two tasks), docs/protocols.md's worked example.
FUTURE = Path(__file__).resolve().parents[1] / "data" / "protocols" / "future_work.toml"

#: The visible-only display level's participant parameters (docs/protocols.md, "Simulating a new level").
VISIBLE_PARAMS = """
[levels.display.visible]
detection_visible = 0.0
detection_ir = -2.5
detection_both = 0.0
reaction_factor = 1.0
false_alarms_per_min = 2.2
tone_error_factor = 1.3
tone_confidence_base = { two_tone = 1.4, one_tone = 1.6 }
"""
