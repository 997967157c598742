"""The thesis overlay (threshold, alpha, hue, flicker) is written once, in
``stimuli.fusion.THESIS_FUSION``: every default of the library, of ``wisar fuse`` and of
``wisar run`` is read from it, so none can drift from the others.

Oracles: the thesis' numbers (2.3.2: threshold 150 on 8-bit IR, 50 % opacity, magenta = hue
300 degrees, flicker 0.5 s on / 0.5 s off), the functions' own signatures, and the help texts read
back through the parser.
"""

from __future__ import annotations

import inspect
import json
import re

import pytest

from stimuli.fusion import THESIS_FUSION, FramePipeline, fuse, heat_colour_table, heat_overlay
from stimuli.calibration.factory import calibration_from_similarity
from stimuli.fusion_cli import fusion_overrides
from stimuli.stimulus_set import load_set
from wisar.cli import build_parser


def defaults(fn) -> dict:
    return {name: p.default for name, p in inspect.signature(fn).parameters.items()
            if p.default is not inspect.Parameter.empty}


def option_helps(command: str) -> dict[str, str]:
    """{option: help text} of a ``wisar`` sub-command, as its parser holds them."""
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices[command]
    return {a.option_strings[0]: a.help or "" for a in sub._actions if a.option_strings}


def test_thesis_fusion_holds_the_thesis_values():
    assert THESIS_FUSION.to_dict() == {"threshold": 150, "alpha": 0.5, "hue_deg": 300.0,
                                       "flicker_on_s": 0.5, "flicker_off_s": 0.5}
    assert THESIS_FUSION.flicker.period_s == 1.0


def test_library_defaults_are_thesis_fusions_fields():
    t = THESIS_FUSION
    assert {k: v for k, v in defaults(fuse).items() if k != "out"} == {
        "threshold": t.threshold, "alpha": t.alpha, "hue_deg": t.hue_deg}
    assert defaults(heat_overlay) == {"threshold": t.threshold, "hue_deg": t.hue_deg}
    assert defaults(heat_colour_table) == {"hue_deg": t.hue_deg}
    d = defaults(FramePipeline.__init__)
    assert (d["threshold"], d["alpha"], d["hue_deg"]) == (t.threshold, t.alpha, t.hue_deg)
    # and a pipeline built without options uses them
    p = FramePipeline(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=(32, 24), ir_size=(32, 24)))
    assert (p.threshold, p.alpha, p.hue_deg) == (t.threshold, t.alpha, t.hue_deg)


@pytest.mark.parametrize("command", ["fuse", "run"])
def test_fusion_options_default_to_the_sets_settings_and_their_help_names_thesis_fusion(command):
    # No option given: no override, so the set's settings (THESIS_FUSION for a set without any) apply.
    required = {"fuse": ["--out", "x.mp4"], "run": ["--run", "1", "--set", "s"]}[command]
    args = build_parser().parse_args([command, *required])
    assert fusion_overrides(args) == {}
    # The thesis values the help texts name, given back as options, are exactly THESIS_FUSION.
    helps = option_helps(command)
    named = {opt: re.search(r"thesis: ([^,)\s]+(?:,[0-9.]+)?)", helps[opt]).group(1)
             for opt in ("--threshold", "--alpha", "--hue", "--flicker")}
    given = build_parser().parse_args([command, *required, *[x for kv in named.items() for x in kv]])
    assert THESIS_FUSION.replace(threshold=0, alpha=1.0, hue_deg=0.0, flicker_on_s=2.0, flicker_off_s=0.0) \
        .replace(**fusion_overrides(given)) == THESIS_FUSION


def test_wisar_fuse_help_names_the_values_it_uses_without_a_set():
    note = option_helps("fuse")["--threshold"]
    t = THESIS_FUSION
    assert f"({t.threshold}, {t.alpha:g}, {t.hue_deg:g}) with the overlay always on" in " ".join(note.split())


def test_the_runners_config_without_options_gives_thesis_fusion_for_a_set_without_settings(tmp_path):
    from study.session import SessionConfig

    root = tmp_path / "set"
    root.mkdir()
    (root / "manifest.json").write_text(json.dumps({
        "format": "wisar-stimuli/2", "name": "no settings", "calibration": "calibration.json",
        "videos": [{"id": "t1", "role": "training", "number": None, "visible": "v.mkv", "ir": "i.mkv",
                    "fps": 10.0, "frames": 6, "targets": "t.csv"}]}))
    sset = load_set(root)
    assert sset.fusion is None
    args = build_parser().parse_args(["run", "--run", "1", "--set", str(root)])
    config = SessionConfig(**fusion_overrides(args), run=1, set_path=root)
    assert config.fusion_settings(sset) == THESIS_FUSION
