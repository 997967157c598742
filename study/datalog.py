"""The runner's hold on a session folder: created exclusively, locked, a disk reserve, a failed start cleared.

The format of the folder (its files, columns, the append-only CSV writer,
session.json, the reader and the resume state) is
:mod:`wisar_common.formats.session`; this module is what only the runner
does to a folder (``docs/formats.md``, "Session folder"):

- :func:`create_session_dir` creates ``sessions/run-NNNN/`` exclusively
  (``os.mkdir`` fails if it exists), so two sessions never share a folder.
- :class:`SessionLock` holds an ``flock`` on ``run-NNNN/.lock`` while a
  runner uses the folder; the kernel drops it when the process dies, which is
  how ``--resume`` tells a crashed session from one still running.
- A full disk: :class:`DiskReserve` keeps a little space that the runner
  frees to mark session.json ``interrupted``.
- :func:`clear_failed_start` empties a folder that
  :func:`wisar_common.formats.session.run_folder_state` calls ``restartable``
  (a start that failed before any data), so it never wedges its run number.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

from wisar_common.errors import InputError
from wisar_common.outputs import check_folder, fsync_dir, os_error
from wisar_common.formats.session import RUN_FILES, run_folder_state, session_dir_name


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
        raise os_error(exc, path, doing="create") from None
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


def clear_failed_start(folder: str | os.PathLike) -> list[str]:
    """Empty a ``restartable`` run folder of the runner's own files.

    ``restartable``: :func:`wisar_common.formats.session.run_folder_state`.
    Removes only :data:`wisar_common.formats.session.RUN_FILES` and the
    runner's temporary files (``.*.tmp-*``); anything else found there is left and makes this an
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
