"""``wisar run --check`` tries the protocol's keys: its ``[[targets]]`` marking keys show their confirmation
and are reported with their kind, its ``[keys]`` abort chord stops the check's video; the preset's keys are
then ordinary keys. Keys are posted on SDL's queue (dummy driver) while the check's video plays."""

from __future__ import annotations

import json

import pytest

from stimuli.fusion.modes import COMPOSE_MODES
from wisar_common.formats.protocol import PRESETS, parse_protocol

PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")
#: The preset with other keys: 'm' for a person, 'k' or '.' for a circle, abort Alt+Shift+E.
OTHER_KEYS = (PRESET_TEXT.replace('keys = ["z"]\nconfirmation = "Person marked"', 'keys = ["m"]\nconfirmation = "Persona marcada"')
              .replace('keys = ["x", "/"]', 'keys = ["k", "."]').replace('abort = "ctrl+shift+q"', 'abort = "alt+shift+e"'))


@pytest.fixture
def pressing_display(monkeypatch):
    """study.rig_check's Display, posting ``script`` {flip number: [(key, mods)]} as the check's video plays."""
    import pygame

    import study.rig_check as rc

    script: dict[int, list[tuple[str, int]]] = {}
    drawn = []

    class Pressing(rc.Display):
        flips = 0

        def flip(self):
            super().flip()
            type(self).flips += 1
            for key, mod in script.get(type(self).flips, []):
                pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.key.key_code(key), mod=mod,
                                                     unicode="" if mod else key, scancode=0))

        def draw_frame(self, frame, *, confirmation=None):
            if confirmation:
                drawn.append(confirmation)
            return super().draw_frame(frame, confirmation=confirmation)

    monkeypatch.setattr(rc, "Display", Pressing)
    return script, drawn


@pytest.mark.slow
def test_the_check_marks_with_the_protocol_s_keys_and_stops_at_its_abort_chord(pressing_display):
    import pygame

    from study.rig_check import rig_check

    script, drawn = pressing_display
    targets = parse_protocol(OTHER_KEYS, source="keys.toml", modes=COMPOSE_MODES).targets
    script.update({5: [("m", 0)], 10: [("z", 0), ("k", 0)], 15: [("q", pygame.KMOD_LCTRL | pygame.KMOD_LSHIFT)],
                   20: [("e", pygame.KMOD_LALT | pygame.KMOD_LSHIFT)]})
    report = rig_check(audio="none", seconds=3.0, window_size=(320, 240), targets=targets)
    # 'z' is no marking key of this protocol, and the preset's abort chord does not stop it: its own does
    assert [(k["key"], k["kind"]) for k in report["keys"]] == [("m", "person"), ("k", "circle")]
    assert report["aborted"] is True and report["frames_shown"] < 90
    assert "Persona marcada" in drawn and "Red circle marked" in drawn and "Person marked" not in drawn


def test_without_a_protocol_the_check_uses_the_preset_s_keys(pressing_display):
    from study.rig_check import rig_check

    script, drawn = pressing_display
    script.update({5: [("z", 0), ("m", 0)], 10: [("/", 0)]})
    report = rig_check(audio="none", seconds=1.0, window_size=(320, 240))
    assert [(k["key"], k["kind"]) for k in report["keys"]] == [("z", "person"), ("/", "circle")]
    assert report["aborted"] is False and set(drawn) == {"Person marked", "Red circle marked"}


@pytest.mark.slow
def test_wisar_run_check_takes_the_keys_of_its_protocol(pressing_display, tmp_path, capsys):
    from wisar.cli import main

    script, _ = pressing_display
    proto = tmp_path / "keys.toml"
    proto.write_text(OTHER_KEYS, encoding="utf-8")
    script.update({5: [("z", 0), ("m", 0), (".", 0)]})
    code = main(["run", "--check", "--protocol", str(proto), "--audio", "none", "--check-seconds", "1",
                 "--window", "320x240"])
    report = json.loads(capsys.readouterr().out)
    assert code == 1 and "tones" in report["not_checked"][0]  # --audio none: never ok
    assert [(k["key"], k["kind"]) for k in report["keys"]] == [("m", "person"), (".", "circle")]
