"""The session folder ``sessions/run-NNNN/`` (format ``wisar-session/1``): its one owner.

A session folder holds ``schedule.json`` (``wisar_common.formats.schedule``),
``session.json``, and three append-only CSV files, ``events.csv``,
``responses.csv`` and ``questionnaire.csv`` (``docs/formats.md``, "Session
folder", describes every field and column). This module names their
columns and codes, writes them (:class:`CsvLog`, :class:`SessionFile`),
reads them back (:func:`read_table`, the one reader, used by the runner's
resume and by ``analysis.scoring``), and builds from a folder what a resumed
session must not do again (:class:`ResumeState`).

Guarantees of the writers:

- :class:`CsvLog` appends one row per :meth:`CsvLog.write` with a single
  ``os.write`` on an ``O_APPEND`` descriptor: when ``write`` returns, the row
  is in the operating system's page cache and survives any death of the
  process (SIGKILL included). Each row is then fsynced (made durable against
  power loss): at once (``fsync="inline"``), or by a helper thread
  (``fsync="background"``, used for events.csv, which gets a row every frame
  flip, so that a slow disk never delays a flip; :meth:`CsvLog.sync` waits
  for it). A file never holds a half-written row from a killed process.
- A full disk: a row that went out only in part is cut off again
  (:meth:`CsvLog.write` raises ``OSError``, the file ends after the last whole
  row).
- :class:`SessionFile` replaces ``session.json`` atomically (write a
  temporary file, fsync, rename, fsync the folder).

The reader's rule for torn rows: a row whose number of fields differs from
the header's is *torn* (only a power loss can leave one: rows go out in one
write; :class:`CsvLog` ends a torn last row with a newline when it reopens
the file, so later rows start on their own line). :func:`read_table` leaves
torn rows out of its table and lists them (:class:`TornRow`), with their file
line number, so that a caller can report them.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd

from wisar_common.errors import InputError
from wisar_common.inputs import read_versioned_json
from wisar_common.outputs import write_json_atomic

SESSION_FORMAT = "wisar-session/1"
#: The version of the session's CSV files, recorded in session.json ``csv_version``. 1: before the
#: protocol file (no ``csv_version`` field); 2: responses.csv may carry the protocol's post-video
#: questions as extra columns before ``t_s``; 3: responses.csv of a protocol with extra factors
#: (``[[factors]]``) has a column per factor (its level) after ``task`` (a session of a protocol without
#: them is written as version 2, unchanged). A reader reads every version up to this one.
CSV_VERSION = 3
#: The version a session of a protocol without extra factors writes (its files are those of version 2).
CSV_VERSION_NO_FACTORS = 2


def csv_version_for(protocol) -> int:
    """The ``csv_version`` a session of ``protocol`` writes: 3 with extra factors, 2 without."""
    return CSV_VERSION if getattr(protocol, "factors", ()) else CSV_VERSION_NO_FACTORS

#: Session status values in session.json.
STATUSES = ("running", "completed", "aborted", "interrupted")

EVENT_COLUMNS = ("t_s", "event", "phase", "trial", "pass", "attempt", "video_id",
                 "frame", "video_t_s", "key", "detail")
#: Values of the ``event`` column.
EVENTS = ("session_start", "session_resume", "screen", "video_start", "flip", "frame_drop",
          "key", "tone_onset", "video_end", "trial_interrupted", "abort", "session_end",
          # issue 10: presses that acted on nothing, keys that are not marking keys, a trial past the timing limits
          "key_discarded", "key_other", "timing_failed")

RESPONSE_COLUMNS = ("run", "phase", "trial", "pass", "attempt", "video_id", "number", "display", "task",
                    "missed_reported", "marked_all_confidence", "high_tones_reported",
                    "low_tones_reported", "tone_confidence",
                    # the video's presentation timing (study.presentation.trial_timing); t_s stays last
                    "frames_shown", "frames_dropped", "late_max_ms", "timing_ok", "t_s")

QUESTIONNAIRE_COLUMNS = ("run", "form", "item", "answer", "text", "t_s")
#: Values of the ``form`` column.
FORMS = ("consent", "pre_training", "followup")

#: The files a runner writes in a run folder (``study.datalog.clear_failed_start`` removes only these).
RUN_FILES = (".lock", ".reserve", "schedule.json", "session.json", "events.csv", "responses.csv", "questionnaire.csv")

#: Top-level fields of session.json that every session's file has once its first screen was shown
#: (``docs/formats.md`` documents each; ``tests/test_formats.py`` compares the two).
SESSION_FIELDS = ("format", "run", "status", "software_version", "started_at", "ended_at", "config", "agent",
                  "clock", "audio", "fusion", "ir_input", "ir_input_description", "set", "audio_details",
                  "display", "keyboard", "pid", "host", "resumes", "training_repeats", "progress", "timing",
                  "protocol", "csv_version")
#: Fields only some session.json files have: ``rebuilt`` (rebuilt after session.json was lost).
OPTIONAL_SESSION_FIELDS = ("rebuilt",)


@dataclass(frozen=True)
class CsvFormat:
    """One CSV file of the session folder.

    Attributes
    ----------
    filename : str
    columns : tuple of str
        The header, in order.
    numeric : tuple of str
        Columns read as float (an empty field is NaN); the others are text.
    fsync : {"inline", "background"}
        How :meth:`CsvLog.open` fsyncs its rows (background for events.csv,
        which gets a row per frame flip).
    """

    filename: str
    columns: tuple[str, ...]
    numeric: tuple[str, ...]
    fsync: str = "inline"


EVENTS_CSV = CsvFormat("events.csv", EVENT_COLUMNS, ("t_s", "trial", "pass", "attempt", "frame", "video_t_s"),
                       fsync="background")
RESPONSES_CSV = CsvFormat("responses.csv", RESPONSE_COLUMNS,
                          ("run", "trial", "pass", "attempt", "number", "missed_reported", "marked_all_confidence",
                           "high_tones_reported", "low_tones_reported", "tone_confidence", "t_s"))
QUESTIONNAIRE_CSV = CsvFormat("questionnaire.csv", QUESTIONNAIRE_COLUMNS, ("run", "t_s"))
#: The three CSV files, by short name (``events``, ``responses``, ``questionnaire``).
CSV_FILES = {"events": EVENTS_CSV, "responses": RESPONSES_CSV, "questionnaire": QUESTIONNAIRE_CSV}


def session_dir_name(run: int) -> str:
    """``run-NNNN`` for run number ``run`` (zero-padded to 4 digits)."""
    return f"run-{int(run):04d}"


# --------------------------------------------------------------------------- writing the CSV files


def _format_value(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        if not math.isfinite(value):
            return ""
        return repr(round(value, 6)) if abs(value) < 1e12 else repr(value)
    return str(value)


class CsvLog:
    """An append-only CSV file, one durable row per :meth:`write`.

    Parameters
    ----------
    path : path-like
        Created with a header row if missing or empty; otherwise appended to
        (its header must equal ``columns``).
    columns : sequence of str
    fsync : {"inline", "background"}
        When each row is fsynced: inside :meth:`write`, or by a helper thread
        right after (see the module docstring).
    """

    def __init__(self, path: str | os.PathLike, columns: Iterable[str], *, fsync: str = "inline") -> None:
        if fsync not in ("inline", "background"):
            raise ValueError(f"fsync must be 'inline' or 'background', got {fsync!r}")
        self.path = Path(path)
        self.columns = tuple(columns)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        size = os.fstat(self._fd).st_size
        self._size = size  # kept up to date by _write_raw (one writer), to cut a part-written row
        if size == 0:
            self._write_raw(self._line(self.columns))
            os.fsync(self._fd)
        else:
            with open(self.path, "r", encoding="utf-8", newline="") as fh:
                header = fh.readline()
            got = next(csv.reader([header]), [])
            if tuple(got) != self.columns:
                os.close(self._fd)
                raise InputError(f"{self.path}: columns are {got}, expected {list(self.columns)}; "
                                 f"this file was not written by this version of the runner")
            with open(self.path, "rb") as fh:
                fh.seek(size - 1)
                if fh.read(1) != b"\n":
                    # Only a power loss can leave a torn last row (a killed
                    # process cannot: rows go out in one write). End it so
                    # new rows start on their own line; readers skip it.
                    self._write_raw("\n")
        self._mode = fsync
        self._pending = 0
        self._synced = 0
        self._cond = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None
        if fsync == "background":
            self._thread = threading.Thread(target=self._fsync_loop, name=f"fsync {self.path.name}", daemon=True)
            self._thread.start()

    @classmethod
    def open(cls, folder: str | os.PathLike, fmt: CsvFormat) -> "CsvLog":
        """The session CSV ``fmt`` of ``folder`` (appended to if it exists), fsynced as ``fmt.fsync`` says."""
        return cls(Path(folder) / fmt.filename, fmt.columns, fsync=fmt.fsync)

    @staticmethod
    def _line(values: Iterable[Any]) -> str:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([_format_value(v) for v in values])
        return buf.getvalue()

    def _write_raw(self, text: str) -> None:
        data = text.encode("utf-8")
        before = self._size
        try:
            n = os.write(self._fd, data)
        except OSError:
            self._undo(before)
            raise
        if n != len(data):  # regular files do not write short unless the disk is full
            self._undo(before)
            raise OSError(errno.ENOSPC, f"short write ({n} of {len(data)} bytes): the disk is full",
                          str(self.path))
        self._size = before + n

    def _undo(self, size: int) -> None:
        """Cut a row that went out only in part (full disk) so the file never keeps half a row."""
        try:
            os.ftruncate(self._fd, size)
        except OSError:
            pass

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one row (missing columns are empty; unknown keys are an error)."""
        unknown = set(row) - set(self.columns)
        if unknown:
            raise KeyError(f"{self.path.name}: unknown columns {sorted(unknown)}; columns are {list(self.columns)}")
        self._write_raw(self._line(row.get(c) for c in self.columns))
        if self._mode == "inline":
            os.fsync(self._fd)
        else:
            with self._cond:
                self._pending += 1
                self._cond.notify_all()

    def _fsync_loop(self) -> None:
        while True:
            with self._cond:
                while self._synced == self._pending and not self._closed:
                    self._cond.wait()
                if self._closed and self._synced == self._pending:
                    return
                target = self._pending
            os.fsync(self._fd)
            with self._cond:
                self._synced = target
                self._cond.notify_all()

    def sync(self) -> None:
        """Block until every row written so far is fsynced."""
        if self._mode == "inline":
            return
        with self._cond:
            while self._synced < self._pending:
                self._cond.wait()

    def close(self) -> None:
        if self._closed:
            return
        if self._thread is not None:
            with self._cond:
                self._closed = True
                self._cond.notify_all()
            self._thread.join()
        self._closed = True
        os.fsync(self._fd)
        os.close(self._fd)

    def __enter__(self) -> "CsvLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- reading the CSV files


@dataclass(frozen=True)
class TornRow:
    """A row left out by :func:`read_table` because its field count differs from the header's.

    Attributes
    ----------
    line : int
        Line of the file where the row ends (the header is line 1).
    values : dict
        The fields it has, by column (those beyond the header's are not kept).
    of : int
        Number of columns of the header.
    fields : int
        Number of fields the row has (more than ``of`` when fields ran together).
    """

    line: int
    values: Mapping[str, str]
    of: int
    fields: int

    def number(self, column: str) -> float | None:
        """The row's value of a numeric ``column``, or None if it is absent, empty or not a number."""
        try:
            value = float(self.values[column])
        except (KeyError, ValueError):
            return None
        return value if math.isfinite(value) else None


@dataclass(frozen=True)
class SessionTable:
    """What :func:`read_table` read: the whole rows and the torn ones.

    Attributes
    ----------
    rows : DataFrame
        One row per whole row of the file, the file's columns in its order:
        numeric columns as float (empty -> NaN), the others as str (empty -> "").
    torn : tuple of TornRow
        The rows left out, in file order.
    """

    rows: pd.DataFrame
    torn: tuple[TornRow, ...] = field(default_factory=tuple)


def _read_header(path: Path) -> list[str] | None:
    try:
        with open(path, "r", encoding="utf-8", newline="") as fh:
            return next(csv.reader(fh), None)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: not a readable CSV ({exc})") from None


def read_table(path: str | os.PathLike, fmt: CsvFormat | None = None, *, required: bool = True) -> SessionTable:
    """Read one CSV file of a session folder: THE reader of events.csv, responses.csv, questionnaire.csv.

    Parameters
    ----------
    path : path-like
    fmt : CsvFormat or None
        The file's format (:data:`EVENTS_CSV`, ...): its columns must all be
        in the header (extra columns are kept), its numeric columns are read
        as float. None: any header, every column read as text.
    required : bool
        True: a missing or empty file is an error (the analysis). False: it
        is an empty table (a resumed session that had not written it yet).

    Returns
    -------
    SessionTable
        The whole rows and the torn rows (module docstring) of the file.

    Raises
    ------
    InputError
        Naming the file: missing or empty (with ``required``), not a CSV, a
        missing column, or a numeric column holding something else than a
        number (naming the line and column).
    """
    path = Path(path)
    columns = fmt.columns if fmt is not None else ()
    if not path.is_file():
        if required:
            raise InputError(f"{path}: file not found; a session folder written by 'wisar run' has it "
                             "(copy the whole run folder, or move the incomplete folder out of SESSIONS)")
        return _empty(fmt)
    header = _read_header(path)
    if not header:
        if required:
            raise InputError(f"{path}: empty file; expected a header row with columns {list(columns)}")
        return _empty(fmt)
    missing = [c for c in columns if c not in header]
    if missing:
        raise InputError(f"{path}: missing columns {missing}; expected the columns {list(columns)} "
                         "(docs/formats.md)")
    numeric = [c for c in (fmt.numeric if fmt is not None else ()) if c in header]
    dtypes = {c: (float if c in numeric else str) for c in header}
    if _all_rows_whole(path, len(header)):
        try:
            # Every row has the header's field count (checked exactly above): pandas' C parser reads
            # the table as the csv module would, several times faster (events.csv has a row per flip).
            rows = pd.read_csv(path, dtype=dtypes, keep_default_na=False, na_values={c: [""] for c in numeric},
                               index_col=False)
            return SessionTable(rows)
        except (ValueError, UnicodeDecodeError):
            pass  # a malformed number (or text): the exact reader below names it
    return _read_exact(path, header, numeric, dtypes)


def _empty(fmt: CsvFormat | None) -> SessionTable:
    columns = list(fmt.columns) if fmt is not None else []
    return SessionTable(pd.DataFrame({c: pd.Series(dtype=float if c in fmt.numeric else str) for c in columns}
                                     if fmt is not None else {}, columns=columns))


def _all_rows_whole(path: Path, n_fields: int) -> bool:
    """Whether every non-blank line of ``path`` has exactly ``n_fields`` comma-separated fields.

    Only for a file without quote characters, where a comma always separates
    fields and a newline always ends a row: then this count is exact. A file
    with quotes returns False, so :func:`_read_exact` (the csv module) decides.
    """
    data = path.read_bytes()
    if b'"' in data:
        return False
    buf = np.frombuffer(data, dtype=np.uint8)
    ends = np.flatnonzero(buf == ord("\n"))
    if not data.endswith(b"\n"):
        ends = np.append(ends, buf.size)
    starts = np.concatenate(([0], ends[:-1] + 1))
    commas = np.flatnonzero(buf == ord(","))
    fields = np.searchsorted(commas, ends) - np.searchsorted(commas, starts) + 1
    blank = ends == starts
    return bool(np.all(fields[~blank] == n_fields))


def _read_exact(path: Path, header: list[str], numeric: list[str], dtypes: dict) -> SessionTable:
    """The reader's rule on any file, with the csv module: whole rows in the table, torn rows listed."""
    # Hand-written (csv module) rather than pandas.read_csv: pandas reads a
    # missing text field as "" (the same as an empty one) and drops extra
    # fields or shifts a row into the index, so it cannot tell a torn row
    # from a whole one; csv.reader gives each row's exact fields.
    rows: list[list[str]] = []
    lines: list[int] = []
    torn: list[TornRow] = []
    n = len(header)
    try:
        with open(path, "r", encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            next(reader, None)
            for r in reader:
                if len(r) == n:
                    rows.append(r)
                    lines.append(reader.line_num)
                elif r:  # a blank line is no row
                    torn.append(TornRow(line=reader.line_num, values=dict(zip(header, r)), of=n, fields=len(r)))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: not a readable CSV ({exc})") from None
    cols = list(zip(*rows)) if rows else [()] * n
    data = {name: (_numbers(path, name, values, lines) if name in numeric else list(values))
            for name, values in zip(header, cols)}
    return SessionTable(pd.DataFrame(data, columns=header).astype(dtypes), tuple(torn))


def _numbers(path: Path, column: str, values: tuple[str, ...], lines: list[int]) -> np.ndarray:
    """A column of text fields as float64 (empty or blank -> NaN), naming the first field that is no number."""
    out = np.full(len(values), np.nan)
    for i, (v, line) in enumerate(zip(values, lines)):
        if v.strip():
            try:
                out[i] = float(v)
            except ValueError:
                raise InputError(f"{path}: row {line}, column '{column}': expected a number or empty, "
                                 f"got {v!r}") from None
    return out


def read_rows(path: str | os.PathLike, *, torn: list[int] | None = None) -> list[dict[str, str]]:
    """The whole rows of a session CSV as dicts of strings ([] if the file is missing or empty).

    :func:`read_table` with every column as text; pass a list as ``torn`` to
    receive the file line numbers (header = line 1) of the torn rows left out.
    """
    table = read_table(path, required=False)
    if torn is not None:
        torn.extend(t.line for t in table.torn)
    return table.rows.to_dict("records")


# --------------------------------------------------------------------------- session.json


def session_json_damaged(path: str | os.PathLike) -> bool:
    """Whether a session.json exists but is not valid JSON (e.g. truncated by a full disk or a copy)."""
    try:
        json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False
    except (OSError, ValueError):
        return True
    return False


def validate_session(data: Mapping[str, Any], path: str | os.PathLike) -> None:
    """Check the fields of a session.json that every reader relies on.

    Raises
    ------
    InputError
        If ``status`` is not one of :data:`STATUSES`.
    """
    status = data.get("status")
    if status not in STATUSES:
        raise InputError(f"{path}: field 'status' must be one of {STATUSES}, got {status!r}")
    version = data.get("csv_version", 1)
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= CSV_VERSION:
        raise InputError(f"{path}: field 'csv_version' must be a CSV format version 1-{CSV_VERSION} (this wisar "
                         f"reads those), got {version!r}; a newer wisar wrote it: analyse it with that version")


def with_factors(columns, factor_keys) -> tuple[str, ...]:
    """``columns`` with the extra factors' columns (``factor_keys``: the trial's level of each) after ``task``,
    where every file of a session and of the analysis puts them; unchanged without factors."""
    columns, factor_keys = tuple(columns), tuple(factor_keys)
    if not factor_keys:
        return columns
    at = columns.index("task") + 1
    return columns[:at] + factor_keys + columns[at:]


def responses_format(questions=(), factors=()) -> CsvFormat:
    """responses.csv's format with a protocol's post-video questions (their keys) as extra columns before ``t_s``
    and its extra factors (their keys: the trial's level, text) after ``task``.

    Old sessions (``csv_version`` 1, no extra columns) read with it too: :func:`read_table` needs
    only the columns of :data:`RESPONSES_CSV`, and the extra ones are kept when present.
    """
    keys = tuple(q.key if hasattr(q, "key") else str(q) for q in questions)
    factor_keys = tuple(f.key if hasattr(f, "key") else str(f) for f in factors)
    if not keys and not factor_keys:
        return RESPONSES_CSV
    columns = with_factors(RESPONSE_COLUMNS, factor_keys)
    return CsvFormat(RESPONSES_CSV.filename, columns[:-1] + keys + columns[-1:],
                     RESPONSES_CSV.numeric + keys, RESPONSES_CSV.fsync)


def read_session(path: str | os.PathLike) -> dict:
    """A session.json as a dict (format checked, ``status`` validated).

    Raises
    ------
    InputError
        If the file is missing, not JSON, of another format, or has a bad status.
    """
    data = read_versioned_json(path, SESSION_FORMAT)
    validate_session(data, path)
    return data


class SessionFile:
    """``session.json`` (format ``wisar-session/1``), replaced atomically on every update."""

    def __init__(self, path: str | os.PathLike, data: dict) -> None:
        self.path = Path(path)
        self.data = dict(data)
        self.data["format"] = SESSION_FORMAT

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SessionFile":
        return cls(path, read_versioned_json(path, SESSION_FORMAT))

    def update(self, **fields: Any) -> None:
        """Set top-level fields and write the file atomically."""
        self.data.update(fields)
        self.save()

    def save(self) -> None:
        out = {"format": SESSION_FORMAT}
        out.update({k: v for k, v in self.data.items() if k != "format"})
        write_json_atomic(self.path, out)


# --------------------------------------------------------------------------- what a folder holds


#: What :func:`run_folder_state` can say about ``run-NNNN``.
RUN_FOLDER_STATES = ("absent", "session", "restartable", "resumable")


def _data_rows(path: Path) -> int:
    """Rows after the header of a session CSV (0 if missing or empty)."""
    if not path.is_file():
        return 0
    with open(path, "rb") as fh:
        return max(0, sum(1 for line in fh if line.strip()) - 1)


def run_folder_state(folder: str | os.PathLike) -> str:
    """What a run folder holds, so that no folder can wedge a run number.

    Returns
    -------
    {"absent", "session", "restartable", "resumable"}
        ``absent``: no folder. ``session``: it has session.json (resume it).
        ``restartable``: no (valid) session.json and no recorded data (a start that
        failed, e.g. on a full disk, before the first screen): the runner may
        clear it and start again. ``resumable``: no session.json, but a
        schedule.json and rows of data: session.json is rebuilt from the
        schedule and the session resumed.
    """
    folder = Path(folder)
    if not folder.exists():
        return "absent"
    if (folder / "session.json").is_file() and not session_json_damaged(folder / "session.json"):
        return "session"
    rows = sum(_data_rows(folder / fmt.filename) for fmt in CSV_FILES.values())
    if rows and (folder / "schedule.json").is_file():
        return "resumable"
    return "restartable"


#: A trial as the resume state names it: (phase, trial, pass) as written in the CSV files
#: (``pass`` is "" in the study phase).
TrialKey = tuple[str, str, str]


def trial_key(phase: str, trial: int, pass_no: int | None) -> TrialKey:
    """The :data:`TrialKey` of a trial, the text :class:`CsvLog` writes for its ``phase, trial, pass``."""
    return (phase, _format_value(trial), _format_value(pass_no))


@dataclass(frozen=True)
class ResumeState:
    """What a session folder says is done, so that a resumed session does not do it again.

    Build it with :meth:`from_folder`.

    Attributes
    ----------
    answered : frozenset of (form, item)
        Questionnaire items with a row in questionnaire.csv (not asked again).
    responded : frozenset of TrialKey
        Trials with a row in responses.csv (not shown again).
    attempts : dict
        TrialKey -> the highest attempt whose video started (events.csv
        ``video_start``; an empty ``attempt`` counts as 1). A trial started
        but not responded to is shown again as attempt + 1.
    training_repeats : tuple of bool
        The answers to the offer to repeat training, pass 1, 2, ...
        (session.json ``training_repeats``).
    clock_offset_s : float
        Where the session clock continues: 1 ms after the last ``t_s`` of
        events.csv (0 if it has none), seconds.
    previous_status : str or None
        session.json ``status`` before this resume.
    torn : tuple of TornRow
        Torn rows left out of the three files (module docstring).
    """

    answered: frozenset[tuple[str, str]] = frozenset()
    responded: frozenset[TrialKey] = frozenset()
    attempts: Mapping[TrialKey, int] = field(default_factory=dict)
    training_repeats: tuple[bool, ...] = ()
    clock_offset_s: float = 0.0
    previous_status: str | None = None
    torn: tuple[TornRow, ...] = ()

    @property
    def study_begun(self) -> bool:
        """Whether a study trial was started or answered (training is then over)."""
        return any(k[0] == "study" for k in list(self.attempts) + list(self.responded))

    @property
    def trials_begun(self) -> bool:
        """Whether a training or study video was started."""
        return any(k[0] in ("training", "study") for k in self.attempts)

    @classmethod
    def from_folder(cls, folder: str | os.PathLike, session: Mapping[str, Any] | None = None) -> "ResumeState":
        """Read the resume state of ``folder``.

        Parameters
        ----------
        folder : path-like
            A session folder (its CSV files may be missing: nothing done).
        session : mapping or None
            Its session.json (as loaded, or rebuilt); None: read
            ``folder/session.json`` if present.

        Raises
        ------
        InputError
            If a CSV file lacks a column or holds a malformed number
            (:func:`read_table`).
        """
        folder = Path(folder)
        if session is None:
            path = folder / "session.json"
            session = read_versioned_json(path, SESSION_FORMAT) if path.is_file() else {}
        # Only the columns resume needs are numbers; trial and pass stay the text written (TrialKey).
        events = read_table(folder / EVENTS_CSV.filename, replace(EVENTS_CSV, numeric=("t_s", "attempt")),
                            required=False)
        responses = read_table(folder / RESPONSES_CSV.filename, replace(RESPONSES_CSV, numeric=()), required=False)
        quest = read_table(folder / QUESTIONNAIRE_CSV.filename, replace(QUESTIONNAIRE_CSV, numeric=()),
                           required=False)
        ev = events.rows
        times = ev["t_s"].to_numpy(dtype=float) if len(ev) else np.empty(0)
        times = times[~np.isnan(times)]
        offset = float(times.max()) + 1e-3 if times.size else 0.0
        attempts: dict[TrialKey, int] = {}
        starts = ev[ev["event"] == "video_start"] if len(ev) else ev
        for phase, trial, pass_no, attempt in zip(starts["phase"], starts["trial"], starts["pass"],
                                                  starts["attempt"]):
            key = (phase, trial, pass_no)
            n = int(attempt) if math.isfinite(attempt) else 0
            attempts[key] = max(attempts.get(key, 0), n or 1)
        r = responses.rows
        q = quest.rows
        repeats = session.get("training_repeats") or []
        return cls(answered=frozenset(zip(q["form"], q["item"])),
                   responded=frozenset(zip(r["phase"], r["trial"], r["pass"])),
                   attempts=attempts, training_repeats=tuple(bool(x) for x in repeats),
                   clock_offset_s=offset, previous_status=session.get("status"),
                   torn=events.torn + responses.torn + quest.torn)
