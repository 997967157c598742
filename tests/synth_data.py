"""One short synthetic set shared by tests/test_synth*.py and tests/test_check.py (made once per test process).

It is made with ``calibration=`` the true mount (so it does not depend on the
calibration stage) and 3 s videos, the shortest the generator allows, which
is enough for every target of the default set to appear.
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

SHORT_DURATION_S = 3.0
SHORT_SEED = 7


@functools.lru_cache(maxsize=None)
def short_set() -> Path:
    """Path of a 10-video x 3 s synthetic set (read-only: copy it before breaking it)."""
    from wisar_common.formats.calibration import save_calibration
    from stimuli.synthetic.flyover import calibration_from_mount, make_synthetic_set

    base = Path(tempfile.mkdtemp(prefix="wisar-test-set-"))
    atexit.register(shutil.rmtree, base, True)
    cal = base / "true_calibration.json"
    save_calibration(calibration_from_mount(), cal)
    return make_synthetic_set(base / "set", seed=SHORT_SEED, duration_s=SHORT_DURATION_S, calibration=cal,
                              show_progress=False, workers=2)
