"""``wisar.simulation.driver.estimate_power`` (the reference route of ``wisar power``) has a mean column per
display level of the protocol and the ratios over the reference level, named as ``wisar power``'s
(``mean_<level>``, ``ratio`` / ``ratio_<level>``); the preset's replications are the ones the code before
gave, byte for byte (tests/data/protocol_golden/estimate_power_*.csv, written by commit 2b73d8f with
``estimate_power(runs=4, reps=3, duration_s=20.0, seed=2)``)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from stimuli.fusion.modes import read_protocol
from tests.helpers.protocols import VISIBLE_PARAMS  # the visible-only level's participant parameters
from wisar.simulation.driver import estimate_power

DATA = Path(__file__).parent / "data"
GOLDEN = DATA / "protocol_golden"


@pytest.mark.slow
def test_the_preset_s_replications_are_those_of_the_code_before_byte_for_byte():
    res = estimate_power(runs=4, reps=3, duration_s=20.0, seed=2, show_progress=False)
    assert res.per_rep.to_csv(index=False) == (GOLDEN / "estimate_power_per_rep.csv").read_text()
    before = pd.read_csv(GOLDEN / "estimate_power_table.csv")
    # the table as before, and the ratio of wisar power (side-by-side / combined) after its columns
    assert list(res.table.columns) == list(before.columns) + ["ratio"]
    assert res.table[list(before.columns)].to_csv(index=False) == (GOLDEN / "estimate_power_table.csv").read_text()
    assert (res.table["ratio"] == res.table["mean_side_by_side"] / res.table["mean_combined"]).all()


@pytest.mark.slow
def test_a_three_display_protocol_gets_a_mean_per_level_and_ratios_over_its_reference(tmp_path):
    params = tmp_path / "visible.toml"
    params.write_text(VISIBLE_PARAMS)
    future = read_protocol(str(DATA / "protocols" / "future_work.toml"))
    res = estimate_power(runs=6, reps=2, duration_s=20.0, seed=1, show_progress=False, protocol=future,
                         params_path=params)
    levels = ["visible", "side_by_side", "combined"]
    assert list(future.display_order) == levels
    means = [f"mean_{d}" for d in levels]
    assert list(res.per_rep.columns) == ["rep", "response", "p"] + means
    assert list(res.table.columns) == ["response", "power", "ci_low", "ci_high", "significant", "fitted", *means,
                                       "median_p", "ratio_side_by_side", "ratio_combined"]
    # every level has trials (the Williams design over 6 cells): every mean is a number, and the ratios are
    # the level's mean over the visible-only one, as wisar power's
    assert res.per_rep[means].notna().all().all()
    t = res.table.set_index("response")
    for d in ("side_by_side", "combined"):
        assert (t[f"ratio_{d}"] == t[f"mean_{d}"] / t["mean_visible"]).all()
    assert set(res.per_rep["response"]) == {"false_positives", "miscounted_tones"}


def test_a_protocol_level_without_parameters_is_refused_by_name():
    from wisar_common.errors import InputError

    future = read_protocol(str(DATA / "protocols" / "future_work.toml"))
    with pytest.raises(InputError, match="no parameters for display level 'visible'"):
        estimate_power(runs=6, reps=1, duration_s=20.0, show_progress=False, protocol=future)
