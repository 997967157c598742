"""Which runs of a study are done, and which run number restores the design's balance next
(``wisar status SESSIONS``, ``wisar run --next``).

A design is balanced over complete blocks (``Protocol.block_size`` consecutive run numbers; 4 in
the thesis: the rows of Table 3.1). When participants drop out (an aborted or interrupted session),
some design rows have fewer completed runs than others. Like PsychoPy's Counterbalance routine,
which tracks how many of each group have been run across sessions, :func:`study_status` counts per
design row the runs completed and in progress (running or interrupted: they may still be
completed), and :func:`next_run` picks the lowest unused run number whose row has the fewest.
Aborted sessions do not count: their row is short and is filled again.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from wisar_common.errors import InputError
from wisar_common.formats.protocol import Protocol
from wisar_common.formats.schedule import schedule_protocol
from wisar_common.formats.session import run_folder_state

_RUN_FOLDER = re.compile(r"^run-(\d{4,})$")
#: Statuses that hold a design row (a completed run, or one that may still be completed).
HOLDING = ("completed", "running", "interrupted", "resumable")


@dataclass(frozen=True)
class RunStatus:
    """One run folder: its run number, design row and status (session.json's, or the folder's state)."""

    run: int
    row: int
    status: str


@dataclass(frozen=True)
class StudyStatus:
    """What :func:`study_status` found.

    Attributes
    ----------
    protocol : Protocol
    runs : tuple of RunStatus
        By run number.
    per_row : tuple of dict
        Per design row: how many runs are ``completed``, ``in_progress`` (running, interrupted or
        resumable) and ``aborted``.
    short_rows : tuple of int
        Rows with fewer completed runs than the row with the most: the design is unbalanced until
        they are run.
    """

    protocol: Protocol
    runs: tuple[RunStatus, ...]
    per_row: tuple[dict[str, int], ...]
    short_rows: tuple[int, ...]


def _run_status(folder: Path) -> str:
    state = run_folder_state(folder)
    if state != "session":
        return state  # restartable (a failed start, no data) or resumable (data, session.json lost)
    try:
        return str(json.loads((folder / "session.json").read_text(encoding="utf-8")).get("status", "unknown"))
    except (OSError, ValueError):
        return "unknown"


def study_status(sessions_dir: str | Path, protocol: Protocol, *, missing_ok: bool = False) -> StudyStatus:
    """The runs of ``sessions_dir`` and the balance of ``protocol``'s design rows.

    With ``missing_ok`` a sessions folder that does not exist yet is a study with no runs
    (``wisar run --next`` before the first session).

    Raises
    ------
    InputError
        If ``sessions_dir`` is not a folder, or a run's schedule.json was made with another protocol
        (naming the run and both protocols).
    """
    root = Path(sessions_dir)
    if missing_ok and not root.exists():
        return StudyStatus(protocol, (), tuple({"completed": 0, "in_progress": 0, "aborted": 0}
                                               for _ in range(protocol.block_size)), ())
    if not root.is_dir():
        raise InputError(f"{root}: not a folder; expected the sessions folder of 'wisar run --sessions DIR'")
    runs = []
    for folder in sorted(root.iterdir()):
        m = _RUN_FOLDER.match(folder.name)
        if not (folder.is_dir() and m):
            continue
        run = int(m.group(1))
        schedule = folder / "schedule.json"
        if schedule.is_file():
            try:
                used = schedule_protocol(json.loads(schedule.read_text(encoding="utf-8")), source=str(schedule))
            except ValueError as exc:
                raise InputError(f"{schedule}: not valid JSON ({exc}); repair or move {folder.name} out") from None
            if used.sha256 != protocol.sha256:
                raise InputError(f"{schedule}: run {run} follows protocol {used.name!r} (sha256 {used.sha256[:12]}...), "
                                 f"not {protocol.name!r} (sha256 {protocol.sha256[:12]}...); give its protocol with "
                                 "--protocol, or keep each protocol's sessions in their own folder")
        runs.append(RunStatus(run, protocol.block_row(run), _run_status(folder)))
    per_row = []
    for row in range(protocol.block_size):
        mine = [r for r in runs if r.row == row]
        per_row.append({"completed": sum(r.status == "completed" for r in mine),
                        "in_progress": sum(r.status in HOLDING[1:] for r in mine),
                        "aborted": sum(r.status == "aborted" for r in mine)})
    most = max(c["completed"] for c in per_row)
    short = tuple(i for i, c in enumerate(per_row) if c["completed"] < most)
    return StudyStatus(protocol, tuple(runs), tuple(per_row), short)


def next_run(status: StudyStatus) -> int:
    """The lowest run number without a folder whose design row has the fewest runs completed or in progress."""
    held = [c["completed"] + c["in_progress"] for c in status.per_row]
    fewest = {i for i, n in enumerate(held) if n == min(held)}
    used = {r.run for r in status.runs}
    run = 0
    while run in used or status.protocol.block_row(run) not in fewest:
        run += 1
    return run


def status_text(status: StudyStatus) -> str:
    """The status as text: per run, per design row, the short rows and the next run."""
    p = status.protocol
    lines = [f"protocol {p.name}: block size {p.block_size} runs (design row = run % {p.block_size})", "",
             f"{'run':<6}{'row':<5}status"]
    lines += [f"{r.run:<6}{r.row:<5}{r.status}" for r in status.runs] or ["(no runs yet)"]
    lines += ["", f"{'row':<5}{'completed':<11}{'in progress':<13}aborted"]
    lines += [f"{i:<5}{c['completed']:<11}{c['in_progress']:<13}{c['aborted']}" for i, c in enumerate(status.per_row)]
    lines.append("")
    if status.short_rows:
        lines.append(f"short rows (fewer completed runs than the fullest): {', '.join(map(str, status.short_rows))}")
    else:
        lines.append("balanced: every design row has the same number of completed runs")
    lines.append(f"next run restoring balance: {next_run(status)} (wisar run --next)")
    return "\n".join(lines)
