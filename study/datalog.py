"""Crash-safe session data: the session folder, append-only CSV logs, session.json.

Guarantees (``docs/formats.md``, "Session folder"):

- :func:`create_session_dir` creates ``sessions/run-NNNN/`` exclusively
  (``os.mkdir`` fails if it exists), so two sessions never share a folder.
- :class:`CsvLog` appends one row per :meth:`CsvLog.write` with a single
  ``os.write`` on an ``O_APPEND`` descriptor: when ``write`` returns, the row
  is in the operating system's page cache and survives any death of the
  process (SIGKILL included). Each row is then fsynced (made durable against
  power loss): at once (``fsync="inline"``), or by a helper thread
  (``fsync="background"``, used for events.csv, which gets a row every frame
  flip, so that a slow disk never delays a flip; :meth:`CsvLog.sync` waits
  for it). A file never holds a half-written row from a killed process.
- :class:`SessionFile` replaces ``session.json`` atomically (write a
  temporary file, fsync, rename, fsync the folder).
- :class:`SessionLock` holds an ``flock`` on ``run-NNNN/.lock`` while a
  runner uses the folder; the kernel drops it when the process dies, which is
  how ``--resume`` tells a crashed session from one still running.
- A full disk: a row that went out only in part is cut off again
  (:meth:`CsvLog.write` raises ``OSError``, the file ends after the last whole
  row); :class:`DiskReserve` keeps a little space that the runner frees to
  mark session.json ``interrupted``.
- :func:`run_folder_state` tells what a ``run-NNNN`` folder holds, so that a
  folder without session.json never wedges its run number
  (:func:`clear_failed_start` for a start that failed before any data).
"""

from __future__ import annotations

import csv
import errno
import io
import math
import os
import threading
from pathlib import Path
from typing import Any, Iterable, Mapping

from wisar_common.errors import InputError
from wisar_common.inputs import read_versioned_json
from wisar_common.outputs import write_json_atomic
from study.formats import SESSION_FORMAT


def session_dir_name(run: int) -> str:
    """``run-NNNN`` for run number ``run`` (zero-padded to 4 digits)."""
    return f"run-{int(run):04d}"


def create_session_dir(sessions_dir: str | os.PathLike, run: int) -> Path:
    """Create ``sessions_dir/run-NNNN`` exclusively and return it.

    Raises
    ------
    InputError
        If the folder already exists (the run was started before).
    """
    sessions_dir = check_sessions_dir(sessions_dir)
    path = sessions_dir / session_dir_name(run)
    try:
        os.mkdir(path)
    except FileExistsError:
        raise InputError(f"{path}: run {run} already has a session folder; continue it with --resume, "
                         f"or choose another --run number (data are never overwritten)") from None
    except OSError as exc:
        from wisar_common.outputs import os_error

        raise os_error(exc, path, doing="create") from None
    from wisar_common.outputs import fsync_dir

    fsync_dir(sessions_dir)
    return path


def check_sessions_dir(sessions_dir: str | os.PathLike, *, create: bool = True) -> Path:
    """The sessions folder, created if missing, refused with one line if it cannot hold sessions.

    Raises
    ------
    InputError
        If ``sessions_dir`` (or a folder above it) is a file, or the folder
        cannot be created or written (read-only, full, permission).
    """
    from wisar_common.outputs import check_folder, os_error

    sessions_dir = Path(sessions_dir)
    if sessions_dir.exists() and not sessions_dir.is_dir():
        raise InputError(f"--sessions {sessions_dir}: is a file, not a folder; give the folder that holds (or "
                         f"will hold) the run-NNNN session folders")
    if not sessions_dir.exists():
        if not create:  # check the nearest existing folder above it instead
            parent = sessions_dir.parent
            while not parent.exists():
                parent = parent.parent
            if not parent.is_dir():
                raise InputError(f"--sessions {sessions_dir}: {parent} is a file, not a folder; give a folder path")
            check_folder(parent, option="--sessions", what="session folders")
            return sessions_dir
        try:
            sessions_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise os_error(exc, sessions_dir, doing="create") from None
    return check_folder(sessions_dir, option="--sessions", what="session folders")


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
    rows = sum(_data_rows(folder / f"{name}.csv") for name in ("events", "responses", "questionnaire"))
    if rows and (folder / "schedule.json").is_file():
        return "resumable"
    return "restartable"


def session_json_damaged(path: str | os.PathLike) -> bool:
    """Whether a session.json exists but is not valid JSON (e.g. truncated by a full disk or a copy)."""
    import json

    try:
        json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return False
    except (OSError, ValueError):
        return True
    return False


#: The files a runner writes in a run folder; :func:`clear_failed_start` removes only these.
RUN_FILES = (".lock", ".reserve", "schedule.json", "session.json", "events.csv", "responses.csv", "questionnaire.csv")


def clear_failed_start(folder: str | os.PathLike) -> list[str]:
    """Empty a ``restartable`` run folder (see :func:`run_folder_state`) of the runner's own files.

    Removes only :data:`RUN_FILES` and the runner's temporary files
    (``.*.tmp-*``); anything else found there is left and makes this an
    error, so no file of someone else is ever deleted.

    Returns
    -------
    list of str
        The names removed.

    Raises
    ------
    InputError
        If the folder has recorded data or foreign files.
    """
    folder = Path(folder)
    if run_folder_state(folder) != "restartable":
        raise InputError(f"{folder}: holds recorded session data; it is not a failed start and is not cleared")
    removed, foreign = [], []
    for p in sorted(folder.iterdir()):
        if p.name in RUN_FILES or (p.name.startswith(".") and ".tmp-" in p.name):
            if p.is_file():
                removed.append(p.name)
        else:
            foreign.append(p.name)
    if foreign:
        raise InputError(f"{folder}: has no session.json but holds files the runner did not write ({foreign}); "
                         f"move them elsewhere, then start the run again")
    for name in removed:
        os.unlink(folder / name)
    return removed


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


def read_rows(path: str | os.PathLike, *, torn: list[int] | None = None) -> list[dict[str, str]]:
    """The rows of a session CSV as dicts of strings ([] if the file is missing).

    A torn row (possible only after a power loss: fewer or more fields than
    the header) is skipped; pass a list as ``torn`` to receive the file line
    numbers (header = line 1) of the rows skipped, so they can be reported.
    """
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, "r", encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return []
        out = []
        for r in reader:
            if len(r) == len(header):
                out.append(dict(zip(header, r)))
            elif r and torn is not None:
                torn.append(reader.line_num)
        return out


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


class DiskReserve:
    """A few kilobytes of disk held by ``run-NNNN/.reserve`` while a session runs.

    When the disk fills up mid-session, :meth:`release` frees them so the
    runner can still mark session.json ``interrupted`` (an atomic replace
    needs room for a second copy of the file). The space is allocated for
    real (``posix_fallocate``), not a sparse file.

    Raises
    ------
    OSError
        If the space cannot be allocated (the disk is already full).
    """

    def __init__(self, folder: str | os.PathLike, nbytes: int = 16 * 1024) -> None:
        self.path = Path(folder) / ".reserve"
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            try:
                os.posix_fallocate(fd, 0, nbytes)
            except (AttributeError, OSError) as exc:
                if isinstance(exc, OSError) and exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                os.write(fd, b"\0" * nbytes)  # a file system without fallocate: write the bytes
            os.fsync(fd)
        except OSError:
            os.close(fd)
            self.release()
            raise
        os.close(fd)

    def release(self) -> None:
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass


class SessionLock:
    """An exclusive ``flock`` on ``folder/.lock`` for as long as the runner uses the folder.

    Raises
    ------
    InputError
        If another live process holds it.
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        import fcntl

        self.path = Path(folder) / ".lock"
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = ""
            try:
                holder = Path(self.path).read_text().strip()
            except OSError:
                pass
            os.close(self._fd)
            raise InputError(f"{folder}: this session is in use by another running process"
                             f"{f' (pid {holder})' if holder else ''}; wait for it to end or stop it first") from None
        os.ftruncate(self._fd, 0)
        os.write(self._fd, str(os.getpid()).encode())

    def release(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)  # closing drops the flock
            self._fd = -1
