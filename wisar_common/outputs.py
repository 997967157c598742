"""Writing outputs safely: one helper for every command that writes (``docs/outputs.md``).

Three promises, the same for every writing command (``rig render``,
``calibrate``, ``synth``, ``fuse``, ``run``, ``simulate``, ``analyze``):

1. **Inputs are never written over.** :func:`refuse_inputs` compares the
   output with every input by resolved path *and* by ``(st_dev, st_ino)``, so
   a hard link or a symlink to an input is refused as well.
2. **Nothing is left half-written.** :func:`atomic_file` yields a temporary
   path in the destination folder; only when the block ends without error is
   it fsynced and renamed over the destination (a rename within a folder is
   atomic on POSIX), otherwise it is removed. :func:`staged_dir` does the same
   for a whole output folder: it is built beside the destination and renamed
   into place, so a failed command leaves the old output or nothing, never a
   half-filled or empty new folder.
3. **A failing disk is bad input, not a crash.** :func:`os_error` turns an
   ``OSError`` (read-only file system, disk full, not a folder, permission
   denied, ...) into an :class:`~wisar_common.errors.InputError` whose one line
   names the path, what happened and what to do; :func:`cli_errors` wraps a
   command so that every such error ends in exit status 2 with that line.
"""

from __future__ import annotations

import errno
import functools
import json
import math
import os
import shutil
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from wisar_common.errors import InputError

#: errno -> (what happened, what to do)
_ERRNO_TEXT = {
    errno.EROFS: ("the file system is read-only", "write to a folder on a writable disk"),
    errno.ENOSPC: ("the disk is full", "free some space (or write to another disk) and run the command again"),
    errno.EDQUOT: ("the disk quota is exhausted", "free some space (or write to another disk) and run the "
                   "command again"),
    errno.ENOTDIR: ("a part of the path is a file, not a folder", "give a path whose folders are folders"),
    errno.EISDIR: ("it is a folder, not a file", "give a file name, not a folder"),
    errno.EACCES: ("permission denied", "choose a location you may write to, or change its permissions"),
    errno.EPERM: ("operation not permitted", "choose a location you may write to, or change its permissions"),
    errno.EEXIST: ("it already exists", "give a new name, or remove the old one first"),
    errno.ENOENT: ("no such file or folder", "check the path; create missing folders first"),
    errno.ENAMETOOLONG: ("the name is too long", "give a shorter path"),
    errno.EIO: ("the disk reported an input/output error", "check the disk, or write to another one"),
    errno.EFBIG: ("the file is too large for this file system", "write to another disk"),
    errno.EMLINK: ("too many links", "write to another folder"),
    errno.ENOTEMPTY: ("the folder is not empty", "give a new or empty folder"),
}


def errno_text(exc: OSError) -> tuple[str, str]:
    """(what happened, what to do) for an ``OSError``, what happened ending in the errno name."""
    what, todo = _ERRNO_TEXT.get(exc.errno, (exc.strerror or str(exc), "check the path and the disk"))
    code = f" ({errno.errorcode.get(exc.errno, exc.errno)})" if exc.errno else ""
    return what + code, todo


#: errnos that only writing meets; for the others a message says "use" (the path may have been read)
_WRITE_ERRNOS = (errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def os_error(exc: OSError, path: str | os.PathLike | None = None, *, doing: str | None = None) -> InputError:
    """An :class:`InputError` of one line for an ``OSError`` met while writing ``path``.

    Parameters
    ----------
    exc : OSError
        The error (its ``errno`` picks the advice; its ``filename`` is used
        when ``path`` is not given).
    path : path-like, optional
        The output the command was writing.
    doing : str, optional
        The verb of the message ("write", "create"); default "write" for the
        errors only writing meets (read-only, full), else "use".

    Returns
    -------
    InputError
        ``"<path>: cannot <doing> it: <what happened> (errno N); <what to do>"``.
    """
    where = path if path is not None else (exc.filename or "output")
    if doing is None:
        doing = "write" if exc.errno in _WRITE_ERRNOS else "use"
    what, todo = errno_text(exc)
    other = f" [{exc.filename}]" if exc.filename and path is not None and str(exc.filename) != str(path) else ""
    if other and _is_our_temporary(exc.filename, path):
        other = ""  # the user named `path`; the hidden file beside it is ours, not theirs
    return InputError(f"{where}: cannot {doing} it: {what}{other}; {todo}")


def _is_our_temporary(name: str | os.PathLike, path: str | os.PathLike) -> bool:
    """Whether ``name`` is a hidden temporary file or folder made beside (or inside) ``path``."""
    n, p = Path(os.fsdecode(name) if isinstance(name, bytes) else name), Path(path)
    return n.name.startswith(".") and (".tmp-" in n.name or ".part" in n.name) and n.parent in (p.parent, p)


def cli_errors(func: Callable[..., int]) -> Callable[..., int]:
    """Wrap a command's ``func`` so an ``OSError`` ends as exit 2 with one line (see :func:`os_error`)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except (BrokenPipeError, KeyboardInterrupt):
            raise
        except OSError as exc:
            raise os_error(exc) from None

    return wrapper


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name the same file: the same resolved path, or the same (device, inode).

    A path that does not exist is the same as another only by resolved path.
    """
    a, b = Path(a), Path(b)
    try:
        if a.resolve() == b.resolve():
            return True
    except OSError:
        pass
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def refuse_inputs(out: str | os.PathLike, inputs: Iterable[str | os.PathLike | None], *,
                  option: str = "--out") -> None:
    """Refuse an output that is one of the inputs (by path, symlink or hard link).

    Raises
    ------
    InputError
        ``"--out X: is the input Y (same file); writing it would destroy the input: give another output"``.
    """
    for inp in inputs:
        if inp is None:
            continue
        if same_file(out, inp):
            how = "the same file" if Path(out).resolve() == Path(inp).resolve() else "a link to the same file"
            raise InputError(f"{option} {out}: is the input {inp} ({how}); writing it would destroy the input: "
                             f"give another {option}")


def check_folder(folder: str | os.PathLike, *, option: str = "--out", what: str = "output") -> Path:
    """Check that ``folder`` exists, is a folder and is writable (before long work starts).

    Raises
    ------
    InputError
        Naming the folder and what to do.
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputError(f"{option}: folder {folder} for the {what} does not exist; create it first")
    if not folder.is_dir():
        raise InputError(f"{option}: {folder} is a file, not a folder; give a folder for the {what}")
    probe = folder / f".wisar-write-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise os_error(exc, folder, doing="write in") from None
    return folder


def temp_name(path: str | os.PathLike) -> Path:
    """A unique hidden name beside ``path`` that keeps its suffix (OpenCV picks the codec by suffix)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}{path.suffix}")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def check_output_file(path: str | os.PathLike, *, inputs: Iterable[str | os.PathLike | None] = (),
                      option: str = "--out", suffixes: Iterable[str] | None = None,
                      what: str = "file") -> Path:
    """Every check :func:`atomic_file` makes, without writing: run it before the long work starts.

    Parameters
    ----------
    path : path-like
        The file the command will write.
    inputs : iterable of path-like
        Files the command reads; ``path`` must not be one of them.
    option : str
        The option that named ``path``, for messages.
    suffixes : iterable of str, optional
        The suffixes the writer can make (``.png``, ``.mp4``...); another is refused.
    what : str
        What the file is, for messages.

    Raises
    ------
    InputError
        An empty name, a name OpenCV or the file system cannot take, an input,
        a folder, a missing or unwritable folder, or an unsupported suffix.
    """
    from wisar_common.inputs import path_text_problem, shown

    if os.fspath(path) in ("", "."):
        raise InputError(f"{option}: an empty file name; give the {what} to write")
    path = Path(path)
    why = path_text_problem(path)
    if why:
        raise InputError(f"{option} {shown(path)}: cannot write it: {why}")
    refuse_inputs(path, inputs, option=option)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a folder; give the name of the {what} to write")
    if suffixes is not None:
        allowed = tuple(s.lower() for s in suffixes)
        if path.suffix.lower() not in allowed:
            got = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
            raise InputError(f"{option} {path}: {got}; the {what} can be written as {', '.join(allowed)}: "
                             f"give a name ending in one of them")
    check_folder(path.parent, option=option)
    return path


def distinct_outputs(outputs: Iterable[tuple[str, str | os.PathLike | None]]) -> None:
    """Refuse one path named by two output options (the second would replace the first).

    Parameters
    ----------
    outputs : iterable of (option, path or None)

    Raises
    ------
    InputError
        ``"--plot X and --json X: the same file; give each output its own name"``.
    """
    seen: list[tuple[str, str | os.PathLike]] = []
    for option, path in outputs:
        if path is None:
            continue
        for other_option, other in seen:
            if same_file(path, other):
                raise InputError(f"{other_option} {other} and {option} {path}: the same file; one output would "
                                 f"replace the other: give each output its own name")
        seen.append((option, path))


@contextmanager
def atomic_file(path: str | os.PathLike, *, inputs: Iterable[str | os.PathLike | None] = (),
                option: str = "--out") -> Iterator[Path]:
    """Write ``path`` through a temporary file in its folder, renamed into place on success.

    Usage::

        with atomic_file(out, inputs=[visible, ir]) as tmp:
            write_everything_to(tmp)
        # now `out` is the new file; on any error the old `out` (or nothing) is left

    Parameters
    ----------
    path : path-like
        The destination file; its folder must exist.
    inputs : iterable of path-like
        Files the command reads; ``path`` must not be one of them.
    option : str
        The option that named ``path``, for messages.

    Raises
    ------
    InputError
        If ``path`` is an input or a folder, its folder is missing, or the
        disk fails (:func:`os_error`); the temporary file is removed.
    """
    path = check_output_file(path, inputs=inputs, option=option)
    tmp = temp_name(path)
    try:
        yield tmp
        if not tmp.exists():
            raise RuntimeError(f"atomic_file: nothing was written to {tmp} for {path}")
        _fsync_file(tmp)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except OSError as exc:
        raise os_error(exc, path, doing="write") from None
    finally:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        except OSError:
            pass


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Replace ``path`` with ``data`` so a crash or a full disk leaves the old file or the new one.

    Raises ``OSError`` as it comes (callers inside the runner decide what a
    full disk means); the temporary file never stays behind.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    fsync_dir(path.parent)


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not any(path.iterdir())


@contextmanager
def staged_dir(path: str | os.PathLike, *, inputs: Iterable[str | os.PathLike | None] = (),
               option: str = "OUT", replace_files: bool = False, what: str = "output") -> Iterator[Path]:
    """Build an output folder beside ``path`` and move it into place only when complete.

    Parameters
    ----------
    path : path-like
        The output folder. Its parent folders are created if missing (and
        removed again if the command fails).
    inputs : iterable of path-like
        Files or folders the command reads; ``path`` must not be one of them.
    option : str
        The argument that named ``path``, for messages.
    replace_files : bool
        False: ``path`` must be new or empty (the finished folder is renamed
        onto it). True: an existing folder is kept and each finished file is
        renamed over its namesake in it (each file is replaced atomically;
        other files there stay).
    what : str
        What the folder holds, for messages.

    Raises
    ------
    InputError
        ``path`` is a file, an input, or (``replace_files`` False) a folder
        that is not empty; or the disk fails. The staging folder and any
        folder created for it are removed.
    """
    path = Path(path)
    refuse_inputs(path, inputs, option=option)
    if path.exists() and not path.is_dir():
        raise InputError(f"{option} {path}: is a file, not a folder; give a new folder for the {what}")
    if path.is_dir() and not replace_files and not _is_empty_dir(path):
        raise InputError(f"{option} {path}: already holds files; give a new (or empty) folder for the {what}, "
                         f"or remove the old one first (nothing is written over)")
    # create missing parents, remembering which, to remove them again on failure
    created: list[Path] = []
    parent = path.parent
    missing = []
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{option} {path}: {parent} is a file, not a folder; give a path whose folders are folders")
    stage = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        for p in reversed(missing):
            os.mkdir(p)
            created.append(p)
        os.mkdir(stage)
        yield stage
        if path.is_dir() and (replace_files and not _is_empty_dir(path)):
            for src in sorted(stage.rglob("*")):
                if src.is_dir():
                    continue
                dst = path / src.relative_to(stage)
                refuse_inputs(dst, inputs, option=option)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
            shutil.rmtree(stage)
        else:
            if path.is_dir():
                os.rmdir(path)  # empty: renaming onto it needs it gone on some systems
            os.rename(stage, path)
        fsync_dir(path.parent)
    except BaseException as exc:
        shutil.rmtree(stage, ignore_errors=True)
        for p in reversed(created):
            try:
                os.rmdir(p)
            except OSError:
                pass
        if isinstance(exc, OSError):
            raise os_error(exc, path, doing="write") from None
        raise


def write_json_atomic(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as JSON so that a crash leaves the old or the new file.

    Writes a temporary file beside ``path``, flushes and fsyncs it, renames it
    over ``path`` and fsyncs the folder. The file is strict JSON (RFC 8259):
    a NaN or infinite number is written as ``null`` (:func:`json_ready`). On any error the temporary file is
    removed and the error is raised (``wisar_common.outputs`` turns it into a
    one-line message).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            dump_json(data, fh, indent=2, sort_keys=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        # a full disk or a crash of the dump must not leave the temporary file behind
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    fsync_dir(path.parent)


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync a folder so a rename or a new file in it is durable (POSIX only)."""
    try:
        fd = os.open(str(folder), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def json_ready(obj: Any) -> Any:
    """``obj`` with only what strict JSON holds: NaN and infinities as None (``null``), numpy values and arrays as
    Python numbers and lists, paths as strings, tuples as lists.

    Python's ``json`` writes NaN as ``NaN``, which is not JSON (RFC 8259): other tools refuse the file. Every JSON
    the project writes goes through here and is dumped with ``allow_nan=False``, so one missed is an error, never
    a bad file. A reader takes ``null`` as "not measured" (e.g. a calibration's ``rms_px``).

    Raises
    ------
    TypeError
        For a value JSON cannot hold.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, bool, int)):
        return obj
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    import numpy as np

    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def dump_json(data: Any, fh, **options: Any) -> None:
    """``json.dump`` of :func:`json_ready` ``(data)`` with ``allow_nan=False``: strict JSON to an open file (stdout)."""
    json.dump(json_ready(data), fh, allow_nan=False, **options)


def dumps_json(data: Any, **options: Any) -> str:
    """``json.dumps`` of :func:`json_ready` ``(data)`` with ``allow_nan=False``: strict JSON as text."""
    return json.dumps(json_ready(data), allow_nan=False, **options)
