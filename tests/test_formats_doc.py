"""docs/formats.md lists exactly the fields the writers write (schedule.json, a stimulus set's manifest)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from wisar_common.formats.schedule import (SCHEDULE_KEYS, SET_KEYS, TONE_KEYS, TRAINING_KEYS, TRIAL_KEYS,
                                           ToneConfig, load_schedule, write_schedule)
from stimuli.stimulus_set import TARGET_COLUMNS, load_set

FORMATS_MD = Path(__file__).resolve().parents[1] / "docs" / "formats.md"


@pytest.fixture(scope="module")
def set_root(short_synth_set):
    return short_synth_set


def _section(heading: str) -> str:
    """The text of docs/formats.md's section whose heading line starts with ``heading``, to the next heading."""
    text = FORMATS_MD.read_text(encoding="utf-8")
    assert f"\n{heading}" in text, f"docs/formats.md has no section {heading!r}"
    return text.split(f"\n{heading}", 1)[1].split("\n#", 1)[0]


def _documented_fields(heading: str) -> set[str]:
    """The field paths in the first column of the field table of a docs/formats.md section."""
    out: set[str] = set()
    for line in _section(heading).splitlines():
        if line.startswith("| `"):
            out |= set(re.findall(r"`([^`]+)`", line.split("|")[1]))
    return out


def _written_fields(value, prefix: str = "") -> set[str]:
    """Every key path of a JSON value: ``set.name``, ``trials[].tones[].pitch``, ..."""
    out: set[str] = set()
    if isinstance(value, dict):
        for key, item in value.items():
            path = f"{prefix}.{key}" if prefix else key
            out |= {path} | _written_fields(item, path)
    elif isinstance(value, list):
        for item in value:
            out |= _written_fields(item, prefix + "[]")
    return out


def test_the_field_paths_of_a_json_value_name_nested_objects_and_list_items():
    value = {"a": 1, "b": {"c": [{"d": 2}, {"e": [{"f": 3}]}]}}
    assert _written_fields(value) == {"a", "b", "b.c", "b.c[].d", "b.c[].e", "b.c[].e[].f"}


def test_formats_md_documents_exactly_the_fields_wisar_schedule_writes(set_root, capsys, tmp_path):
    from wisar.cli import main

    assert main(["schedule", "--run", "5", "--set", str(set_root)]) == 0
    printed = json.loads(capsys.readouterr().out)
    written = _written_fields(printed)
    documented = _documented_fields("### schedule.json")
    assert written - documented == set(), "written but not in docs/formats.md"
    assert documented - written == set(), "in docs/formats.md but not written"
    # the runner's file (write_schedule) holds the same fields and reads back; the format module names each
    write_schedule(tmp_path / "schedule.json", printed)
    assert load_schedule(tmp_path / "schedule.json") == printed
    assert _written_fields(json.loads((tmp_path / "schedule.json").read_text())) == written
    named = (set(SCHEDULE_KEYS) | {f"set.{k}" for k in SET_KEYS}
             | {f"tone_config.{k}" for k in ToneConfig().to_dict()}
             | {f"trials[].{k}" for k in TRIAL_KEYS} | {f"training[].{k}" for k in TRAINING_KEYS}
             | {f"{t}[].tones[].{k}" for t in ("trials", "training") for k in TONE_KEYS}
             | {f"protocol.{k}" for k in ("name", "sha256", "text")})
    assert written == named


def test_formats_md_documents_every_manifest_field_and_targets_column_wisar_synth_writes(set_root):
    manifest = json.loads((set_root / "manifest.json").read_text(encoding="utf-8"))
    written = _written_fields(manifest)
    documented = _documented_fields("## Stimulus set")
    assert written - documented == set(), "written by wisar synth but not in docs/formats.md"
    # the two optional version 2 fields are documented (with their own fields) and not written by synth,
    # nor is the protocol the set names (written by 'wisar synth --protocol' only)
    assert documented - written == {"fusion", "ir_input", "protocol"}
    match = re.search(r"Targets CSV.*?columns `([^`]+)`", _section("## Stimulus set"), re.S)
    assert match, "docs/formats.md: no targets CSV column list"
    columns = tuple(c.strip() for c in match.group(1).split(","))
    assert columns == TARGET_COLUMNS
    sset = load_set(set_root)
    for v in sset.videos:
        assert tuple(v.targets.read_text(encoding="utf-8").splitlines()[0].split(",")) == TARGET_COLUMNS
