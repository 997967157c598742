"""The short synthetic stimulus set the runner, synthetic-set and check tests share.

It is made with ``calibration=`` the true mount (so it does not depend on the
calibration stage) and 3 s videos, the shortest the generator allows, which
is enough for every target of the default set to appear. 8 study + 2 training
videos. The ``short_synth_set`` fixture (tests/conftest.py) makes it once per
test session; it is shared, so copy it before breaking it.
"""

from __future__ import annotations

from pathlib import Path

SHORT_DURATION_S = 3.0
SHORT_SEED = 7


def make_short_set(base: Path) -> Path:
    """Write the true calibration and the 10-video x 3 s set under ``base``; return the set's folder."""
    from wisar_common.formats.calibration import save_calibration
    from stimuli.synthetic.flyover import calibration_from_mount, make_synthetic_set

    cal = base / "true_calibration.json"
    save_calibration(calibration_from_mount(), cal)
    return make_synthetic_set(base / "set", seed=SHORT_SEED, duration_s=SHORT_DURATION_S, calibration=cal,
                              show_progress=False, workers=2)
