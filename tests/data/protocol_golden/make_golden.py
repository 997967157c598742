"""Regenerate the golden data of the thesis preset (tests/test_protocol.py) -- run once, from the code
BEFORE the protocol file existed (commit f917ad9), so the preset is checked against the old behaviour.

    python tests/data/protocol_golden/make_golden.py

Writes schedules_0_63.json.gz: ``{run: schedule.json content}`` for runs 0-63 of the set in
``set/manifest.json`` (8 study videos of 60 s, 2 training videos of 30 s, at 30 fps; no video files:
a schedule needs only the manifest).
"""

import gzip
import json
from pathlib import Path

from stimuli.stimulus_set import load_set
from study.schedule import make_schedule

HERE = Path(__file__).resolve().parent


def main() -> None:
    stim = load_set(HERE / "set")
    out = {str(run): make_schedule(run, stim) for run in range(64)}
    with gzip.open(HERE / "schedules_0_63.json.gz", "wt", encoding="utf-8") as fh:
        json.dump(out, fh, sort_keys=True)


if __name__ == "__main__":
    main()

# The other files here were written by the same code (commit f917ad9), by the reduced demo
# `wisar demo --out DIR --runs 4 --duration-s 3 --rig-pairs 6` (tests/helpers/demo.py):
# reduced_demo_lsmeans.csv / reduced_demo_anova.csv are its report's lsmeans.csv and anova.csv, and
# session_before_protocols/ is its sessions/run-0001 (a session folder from before the protocol file
# and the CSV format version existed; it must stay readable: tests/test_protocol.py). The reduced
# demo's report depends on stage 1 too (rendering, calibration, thresholds), which other changes may
# alter on purpose, so no test pins it: compare a new reduced demo's lsmeans.csv / anova.csv with
# these by hand when the protocol code changes (they were byte-identical with the thesis preset).
# The pinned check of the simulation + analysis is fast_lsmeans.py (stage 1 left out).
