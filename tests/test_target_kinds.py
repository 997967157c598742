"""Target kinds beyond the thesis' person and red circle (issue 23, "targets and keys").

A protocol declares a third kind (here ``vehicle``, key ``v``) in ``[[targets]]``; a stimulus set holds
ground truth of it; ``wisar check`` refuses a kind its protocol does not declare, naming it; the
runner, the scoring, the analysis and the simulated participant handle the kind as they handle the
thesis' two. The thesis preset stays as it was (tests/test_protocol.py's golden files).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest

from stimuli.fusion.modes import COMPOSE_MODES
from wisar_common.errors import InputError
from wisar_common.formats.protocol import PRESETS, parse_protocol

PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")

#: The [[targets]] block docs/protocols.md adds for a third kind.
VEHICLE_BLOCK = ('[[targets]]\nkind = "vehicle"\nname = "Vehicle"\nexample = "a vehicle"\nkeys = ["v"]\n'
                 'confirmation = "Vehicle marked"\n\n')


def vehicle_protocol_text(text: str = PRESET_TEXT) -> str:
    """The preset with a vehicle kind (key 'v') after its two, and its own name (as docs/protocols.md edits it)."""
    assert "\n[keys]" in text and 'name = "thesis2009"' in text
    return (text.replace("\n[keys]", "\n" + VEHICLE_BLOCK + "[keys]", 1)
            .replace('name = "thesis2009"', 'name = "thesis-with-vehicles"', 1))


def _parse(text: str):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


def _targets_csv(path: Path, kinds) -> Path:
    rows = [{"target_id": f"t{i}", "kind": k, "variant": "", "detectable_in": "both", "frame": 3, "x": 1.0,
             "y": 2.0, "w": 5.0, "h": 5.0} for i, k in enumerate(kinds)]
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


# ---------------------------------------------------------------------- the protocol declares the kind

def test_a_protocol_declares_a_third_kind_with_its_key_words_and_confirmation():
    t = _parse(vehicle_protocol_text()).targets
    assert t.kind_names == ("person", "circle", "vehicle")
    assert t.kind_of_key == {"z": "person", "x": "circle", "/": "circle", "v": "vehicle"}
    assert t.confirmations["v"] == "Vehicle marked" and t.keys_of("vehicle") == ("v",)


@pytest.mark.parametrize("old, new, message", [
    ('kind = "vehicle"', 'kind = "blue car"', "targets[2].kind: expected the kind as the targets CSVs name it"),
    ('kind = "vehicle"', 'kind = "person"', "targets[2].kind: duplicate kind 'person' (also targets[0])"),
    ('keys = ["v"]', 'keys = ["z"]', "targets[2].keys[0]: key 'z' marks two kinds: 'vehicle' and 'person'"),
    ('keys = ["v"]', 'keys = ["q"]', "targets[2].keys[0]: key 'q' is part of the abort chord"),
    ('keys = ["v"]', 'keys = ["V"]', "targets[2].keys[0]: expected one lower-case character"),
])
def test_a_bad_third_kind_is_refused_with_one_line_naming_the_field(old, new, message):
    text = vehicle_protocol_text()
    block = VEHICLE_BLOCK.replace(old, new)
    with pytest.raises(InputError) as exc:
        _parse(text.replace(VEHICLE_BLOCK, block))
    assert message in str(exc.value) and "\n" not in str(exc.value)


# ---------------------------------------------------------------------- the stimulus set holds it

def test_a_targets_csv_holds_any_kind_name_and_refuses_what_cannot_be_one(tmp_path):
    from stimuli.stimulus_set import load_targets, targets_value_problems

    ok = load_targets(_targets_csv(tmp_path / "ok.csv", ["person", "vehicle", "back_pack2"]))
    assert list(ok["kind"]) == ["person", "vehicle", "back_pack2"]
    bad = _targets_csv(tmp_path / "bad.csv", ["person", "red circle", "2cv"])
    with pytest.raises(InputError, match=r"row 3, column 'kind': expected a kind name.*got 'red circle'"):
        load_targets(bad)
    [(col, msg)] = targets_value_problems(bad)
    assert col == "kind" and "2 rows (3, 4)" in msg and "'2cv', 'red circle'" in msg
    # a caller that knows the protocol's kinds refuses any other by name
    with pytest.raises(InputError, match=r"row 3, column 'kind': expected one of \('person', 'circle'\), got 'vehicle'"):
        load_targets(_targets_csv(tmp_path / "v.csv", ["person", "vehicle"]), kinds=("person", "circle"))


@pytest.fixture()
def vehicle_set(short_synth_set, tmp_path):
    """A copy of the short synthetic set whose v1 has a vehicle (hand-written ground truth, docs/stimuli.md)."""
    s = tmp_path / "set"
    shutil.copytree(short_synth_set, s)
    add_vehicle(s, "v1")
    return s


def add_vehicle(set_dir: Path, video_id: str, *, first: int = 20, last: int = 60) -> pd.DataFrame:
    """Append a vehicle seen in frames first..last of ``video_id`` to its targets CSV; return its rows."""
    import json

    manifest = json.loads((set_dir / "manifest.json").read_text())
    entry = next(v for v in manifest["videos"] if v["id"] == video_id)
    path = set_dir / entry["targets"]
    rows = pd.DataFrame({"target_id": f"{video_id}_veh1", "kind": "vehicle", "variant": "blue_car",
                         "detectable_in": "visible", "frame": range(first, last + 1), "x": 40.0, "y": 50.0,
                         "w": 24.0, "h": 12.0})
    pd.concat([pd.read_csv(path, keep_default_na=False, dtype={"variant": str}), rows]).to_csv(path, index=False)
    return rows


@pytest.mark.slow
def test_check_refuses_a_kind_the_protocol_does_not_declare_by_name_and_accepts_it_once_declared(vehicle_set):
    from stimuli.check import check_set

    problems = check_set(vehicle_set, protocol=_parse(PRESET_TEXT))
    assert [(p.field, "kind 'vehicle'" in p.message and "thesis2009" in p.message) for p in problems] == \
        [("kind", True)], problems
    assert "41 rows" in problems[0].message and "kind = 'vehicle'" in problems[0].message
    assert check_set(vehicle_set, protocol=_parse(vehicle_protocol_text())) == []
