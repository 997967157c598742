"""The reduced demo the demo and simulate tests share: ``wisar demo --runs 4 --duration-s 3 --rig-pairs 6 --jobs 1``.

Run as a subprocess (the real command line, headless). Its simulated sessions
are what the simulate tests inspect, so the whole chain (rig -> calibrate ->
synth -> check -> simulate -> analyze) runs once per test session (the
``reduced_demo`` fixture, tests/conftest.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from tests.helpers.env import wisar

REDUCED_RUNS = 4
REDUCED_DURATION_S = 3.0
REDUCED_RIG_PAIRS = 6
REDUCED_JOBS = 1


@dataclass(frozen=True)
class DemoRun:
    out: Path
    returncode: int
    stdout: str
    stderr: str


def run_reduced_demo(base: Path) -> DemoRun:
    """Run the reduced demo into ``base/demo``; its exit status and output."""
    out = base / "demo"
    # --jobs 1: the set rendered and the sessions run without a second worker process to start (each started
    # process imports the application again, 1-2 CPU-s); the parallel paths stay covered by the short synthetic
    # set (2 workers) and tests/test_frame_cache.py (2 simulation jobs). The files are the same for any --jobs.
    proc = wisar("demo", "--out", str(out), "--runs", str(REDUCED_RUNS), "--duration-s", str(REDUCED_DURATION_S),
                 "--rig-pairs", str(REDUCED_RIG_PAIRS), "--jobs", str(REDUCED_JOBS))
    return DemoRun(out=out, returncode=proc.returncode, stdout=proc.stdout, stderr=proc.stderr)


#: session.json keys that differ between any two runs of the same session (wall-clock times, process)
VARYING = ("started_at", "ended_at", "pid")


def assert_same_session(a: Path, b: Path) -> None:
    """Session folders ``a`` and ``b`` hold the same session: the same CSV logs and schedule byte for byte, the same
    session.json but for its wall-clock times, process id and sessions folder."""
    for name in ("events.csv", "responses.csv", "questionnaire.csv", "schedule.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ja, jb = (json.loads((f / "session.json").read_text(encoding="utf-8")) for f in (a, b))
    for j in (ja, jb):
        for k in VARYING:
            j.pop(k, None)
        j["config"].pop("sessions_dir")
    assert ja == jb
