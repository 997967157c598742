"""A stimulus set's identity is its content: manifest, calibration, targets and video files.

The manifest alone does not say what participants saw: a video re-encoded or
overwritten in place (``wisar fuse --out SET/v2_visible.mp4``) or a targets
CSV edited leaves ``manifest.json`` as it was. So the identity of a set is
the SHA-256 of every file it names, and of the list of those hashes.

Hashing videos is slow, so the hashes are cached beside the manifest in
``SET/.wisar-content.json`` (format ``wisar-set-content/1``) with the size
and modification time (``st_mtime_ns``) each hash was computed for; a file
whose size and mtime still match is not read again. The same file keeps the
*recorded* identity of the set (written by ``wisar synth``, or by the first
``wisar check`` of a set made by hand, or by ``wisar check --record``):
``wisar check`` reports every file whose content differs from it. Its fields::

    {"format": "wisar-set-content/1",
     "files": {relative path: {"sha256": hex, "size": bytes, "mtime_ns": int}, ...},
     "recorded": {"sha256": combined hex, "files": {relative path: hex}} or null}

A cache that cannot be read or is of another format is ignored (the hashes
are computed again).

Sessions record :func:`set_identity` in ``session.json`` (``set.content``);
a resume and the analysis compare it with the set they are given
(:func:`compare_identity`) and name the file that changed.

Paths in a manifest must stay inside the set (:func:`path_problem`): no
absolute paths, no ``..`` leading out, no symlink pointing out.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from wisar_common.inputs import sha256_file
from wisar_common.outputs import write_json_atomic

CACHE_NAME = ".wisar-content.json"
CACHE_FORMAT = "wisar-set-content/1"


def path_problem(root: str | os.PathLike, rel: str) -> str:
    """Why the manifest path ``rel`` is not a file path inside the set ``root`` ('' when it is).

    Refused: absolute paths, paths that lead out of the set with ``..``, and
    paths that resolve (through symlinks) outside the set folder.
    """
    root = Path(root)
    if os.path.isabs(rel) or rel.startswith("~"):
        return f"must be a path relative to the set folder, got the absolute path {rel!r}; copy the file into the set"
    resolved_root = root.resolve()
    target = (root / rel).resolve()
    if target != resolved_root and resolved_root not in target.parents:
        return (f"{rel!r} leads outside the set folder {root}; every file of a set must be inside it "
                f"(copy the file into the set and name it relative to the set)")
    return ""


def set_files(sset) -> dict[str, Path]:
    """The files of a loaded set by path relative to its root: manifest, calibration, videos (each frame
    of an IR frame folder), targets."""
    root = Path(sset.root)
    files = {"manifest.json": Path(sset.manifest_path), _rel(root, sset.calibration): Path(sset.calibration)}
    for v in sset.videos:
        for p in (v.visible, v.ir, v.targets):
            p = Path(p)
            if p.is_dir():  # an IR frame folder (16-bit PNG/TIFF): every frame file in it is content
                for frame in sorted(q for q in p.iterdir() if q.is_file() and not q.name.startswith(".")):
                    files[_rel(root, frame)] = frame
            else:
                files[_rel(root, p)] = p
    return dict(sorted(files.items()))


def _rel(root: Path, p: Path) -> str:
    try:
        return Path(p).relative_to(root).as_posix()
    except ValueError:
        return str(p)


def _load_cache(root: Path) -> dict:
    try:
        data = json.loads((root / CACHE_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {"format": CACHE_FORMAT, "files": {}, "recorded": None}
    if not isinstance(data, dict) or data.get("format") != CACHE_FORMAT or not isinstance(data.get("files"), dict):
        return {"format": CACHE_FORMAT, "files": {}, "recorded": None}
    data.setdefault("recorded", None)
    return data


def _save_cache(root: Path, data: dict) -> None:
    try:
        write_json_atomic(root / CACHE_NAME, data)
    except OSError:
        pass  # a read-only set: the hashes are recomputed next time, nothing else changes


def content_hashes(sset, *, save: bool = True) -> dict[str, str]:
    """SHA-256 of every file of the set (missing files are left out), using and refreshing the cache.

    Returns
    -------
    dict
        Relative path -> hex SHA-256, sorted by path.
    """
    root = Path(sset.root)
    cache = _load_cache(root)
    entries = cache["files"]
    out: dict[str, str] = {}
    changed = False
    for rel, path in set_files(sset).items():
        try:
            st = os.stat(path)
        except OSError:
            continue
        e = entries.get(rel)
        if isinstance(e, dict) and e.get("size") == st.st_size and e.get("mtime_ns") == st.st_mtime_ns \
                and isinstance(e.get("sha256"), str):
            out[rel] = e["sha256"]
            continue
        digest = sha256_file(path)
        entries[rel] = {"sha256": digest, "size": st.st_size, "mtime_ns": st.st_mtime_ns}
        out[rel] = digest
        changed = True
    if changed and save:
        _save_cache(root, cache)
    return out


def combined_sha256(files: dict[str, str]) -> str:
    """One SHA-256 over the sorted ``path sha256`` lines: the set's identity in one value."""
    h = hashlib.sha256()
    for rel in sorted(files):
        h.update(f"{rel} {files[rel]}\n".encode("utf-8"))
    return h.hexdigest()


def set_identity(sset) -> dict:
    """``{"sha256": combined, "files": {relative path: sha256}}`` of the set as it is now."""
    files = content_hashes(sset)
    return {"sha256": combined_sha256(files), "files": files}


def diff_files(recorded: dict[str, str], current: dict[str, str]) -> list[str]:
    """One phrase per file that differs: changed, missing now, or new."""
    out = []
    for rel in sorted(set(recorded) | set(current)):
        a, b = recorded.get(rel), current.get(rel)
        if a == b:
            continue
        if b is None:
            out.append(f"{rel} is missing (or no longer named by the manifest)")
        elif a is None:
            out.append(f"{rel} is new")
        else:
            out.append(f"{rel} changed (sha256 {a[:12]}... then, {b[:12]}... now)")
    return out


def compare_identity(recorded: dict | None, sset) -> str:
    """'' when ``recorded`` (a :func:`set_identity` from a session) matches the set, else what differs.

    A session written before set identities were recorded (``recorded`` None)
    is not compared here (its manifest and calibration hashes still are).
    """
    if not isinstance(recorded, dict) or not isinstance(recorded.get("files"), dict):
        return ""
    current = content_hashes(sset)
    diffs = diff_files(recorded["files"], current)
    return "; ".join(diffs)


def record_identity(sset) -> dict:
    """Make the set's current content its recorded identity (``wisar synth``, ``wisar check --record``)."""
    files = content_hashes(sset)
    root = Path(sset.root)
    cache = _load_cache(root)
    cache["recorded"] = {"sha256": combined_sha256(files), "files": files}
    write_json_atomic(root / CACHE_NAME, cache)
    return cache["recorded"]


def verify_recorded(sset, *, record_if_missing: bool = True) -> list[str]:
    """Files whose content differs from the set's recorded identity (``wisar check``).

    When no identity is recorded yet, the current content is recorded (if the
    set folder is writable) and nothing is reported.
    """
    root = Path(sset.root)
    recorded = _load_cache(root).get("recorded")
    if not isinstance(recorded, dict) or not isinstance(recorded.get("files"), dict):
        if record_if_missing:
            try:
                record_identity(sset)
            except OSError:
                pass
        return []
    return diff_files(recorded["files"], content_hashes(sset))
