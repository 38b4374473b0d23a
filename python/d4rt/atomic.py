"""Publishing files and folders atomically, and replacing or deleting only what d4rt wrote.

Atomic: every file or folder is written under a unique temporary sibling name
(``.<name>.partial-<pid>-<random>``) and renamed into place once complete, so a path that
exists is always a finished result, whenever the writer was killed.

Owned: a folder d4rt writes into keeps, at its top, a record (:data:`RECORD`: one path a
line, relative to the record's folder) of the files d4rt wrote in it, at any depth. A re-run
removes only those (:func:`clear`) and d4rt's own temporary names; a file no record lists
(the record of its folder or of any folder above) is the user's, and is never replaced
(:func:`recorded_in`, :func:`atomic_dir`) or deleted. One record at the top, none in the
subfolders: tools that list an image folder (gsplat pairs sorted file lists) see only images.
"""

from __future__ import annotations

import glob
import hashlib
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

RECORD = ".d4rt-written"
"""At the top of a folder d4rt writes: the paths (relative, '/'-separated) of the files it wrote."""
LOCK_NAME = ".d4rt.lock"
"""The lock file of an output folder (``d4rt.io.folders.claim``)."""
_OWN_NAMES = {RECORD, LOCK_NAME}
_TEMPORARY = re.compile(r"\..+\.(partial|old)-(?P<pid>\d+)-[0-9a-f]{8}(\.[^.]*)?")
_NAME_MAX = 255  # bytes in one path component on Linux, macOS and Windows
_recording: ContextVar[tuple[Path, dict[Path, set[str]]] | None] = ContextVar("d4rt_recording", default=None)
"""Inside :func:`recorded_in`: its folder, and the records read so far (folder -> paths)."""


# ---- atomic publishing -------------------------------------------------------------------
def _sibling(path: Path, tag: str, suffix: str = "") -> Path:
    """A hidden sibling of ``path`` unique to this writer (process id + random); a long stem
    is shortened (its head and a hash of it) so the name fits in one path component."""
    stem = path.name.removesuffix(suffix)
    tail = f".{tag}-{os.getpid()}-{secrets.token_hex(4)}{suffix}"
    if len(f".{stem}{tail}".encode()) > _NAME_MAX:
        digest = hashlib.sha256(stem.encode()).hexdigest()[:12]
        room = _NAME_MAX - len(tail.encode()) - len(digest) - 2
        stem = stem.encode()[:max(room, 0)].decode(errors="ignore") + "~" + digest
    return path.with_name(f".{stem}{tail}")


def is_temporary(name: str) -> bool:
    """Whether ``name`` is one of d4rt's temporary names (:func:`_sibling`)."""
    return _TEMPORARY.fullmatch(name) is not None


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary sibling path (same suffix, so writers that go by it still work);
    rename it onto ``path`` only on success, remove it otherwise. Inside
    :func:`recorded_in`, ``path`` is first checked and recorded as d4rt's."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"cannot write the file {path}: a folder of that name is in the way")
    path.parent.mkdir(parents=True, exist_ok=True)
    _claim_file(path)
    tmp = _sibling(path, "partial", path.suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        _remove(tmp)


@contextmanager
def atomic_dir(path: str | Path):
    """Yield a new empty temporary sibling folder; on success it is recorded (a :data:`RECORD`
    at its top lists every file in it) and takes the place of ``path`` (an old folder there is renamed
    aside, the new one renamed in, the old one deleted), on failure it is deleted. ``path`` is
    thus always absent, the old folder or the new one, never a part. An old folder holding
    anything d4rt did not write there (at any depth), or a file at ``path``, is refused
    (ValueError naming it), before the work and again before the swap."""
    path = Path(path).absolute()
    _refuse_replacing(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans(path)
    tmp, old = _sibling(path, "partial"), None
    tmp.mkdir()
    try:
        yield tmp
        _append(tmp, sorted((Path(d) / f).relative_to(tmp).as_posix() for d, _, files in os.walk(tmp)
                            for f in files if f not in _OWN_NAMES))
        if path.exists() or path.is_symlink():
            _refuse_replacing(path)
            old = _sibling(path, "old")
            path.rename(old)
        tmp.rename(path)
    finally:
        _remove(tmp)
    if old is not None:
        _remove(old)


def _remove_orphans(path: Path) -> None:
    """Remove the temporary siblings of ``path`` left by writers that were killed (their
    process is gone; a live one's are left alone)."""
    if os.name == "nt":
        return
    for sibling in path.parent.glob(f".{glob.escape(path.name)}.*"):
        found = _TEMPORARY.fullmatch(sibling.name)
        if found and sibling.name.startswith(f".{path.name}.") and not _alive(int(found["pid"])):
            _remove(sibling)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: alive
        return True
    return True


def _refuse_replacing(path: Path) -> None:
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise ValueError(f"refusing to replace {path}: it is a file or link, not a folder d4rt wrote")
    stray = foreign_file(path)
    if stray is not None:
        raise ValueError(f"refusing to replace {path}: it holds {stray}, which d4rt did not write there; "
                         "move it, or choose another folder")


# ---- what d4rt wrote ---------------------------------------------------------------------
def recorded(folder: Path) -> list[str]:
    """The paths :data:`RECORD` lists in ``folder``, in the order written (complete lines only:
    a writer killed mid-line left no path)."""
    try:
        text = (folder / RECORD).read_text(encoding="utf-8")
    except (FileNotFoundError, NotADirectoryError):
        return []
    return [line for line in text.split("\n")[:-1] if line]


def _append(folder: Path, paths: list[str]) -> None:
    if paths:
        with open(folder / RECORD, "a", encoding="utf-8") as f:
            f.write("".join(p + "\n" for p in paths))


def is_recorded(path: str | Path, cache: dict[Path, set[str]] | None = None) -> bool:
    """Whether a record of d4rt's lists ``path``: that of its folder or of any folder above
    (``cache``: records already read, folder -> paths, filled as it reads)."""
    path = Path(path).absolute()
    cache = {} if cache is None else cache
    for folder in path.parents:
        if folder not in cache:
            cache[folder] = set(recorded(folder))
        if path.relative_to(folder).as_posix() in cache[folder]:
            return True
    return False


def foreign_file(folder: str | Path) -> Path | None:
    """The first entry (in sorted order, at any depth; a symlink counts as an entry, never
    followed) under ``folder`` that d4rt did not write: no record lists it and it is no
    record, lock or temporary name of d4rt's. None when there is none (or no folder)."""
    folder = Path(folder).absolute()
    if not folder.is_dir() or folder.is_symlink():
        return None
    cache: dict[Path, set[str]] = {}
    for directory, dirs, files in os.walk(folder):
        directory = Path(directory)
        dirs.sort()
        for name in sorted(files + [d for d in dirs if (directory / d).is_symlink()]):
            if name not in _OWN_NAMES and not is_temporary(name) and not is_recorded(directory / name, cache):
                return directory / name
    return None


def clear(folder: str | Path) -> None:
    """Remove the files every record under ``folder`` lists (newest first: a folder's
    completion marker, written last, goes first) and d4rt's temporary names beside them, then
    empty the records. Nothing else is touched."""
    folder = Path(folder)
    state = _recording.get()
    if state is not None:
        state[1].clear()  # the records change: read them again
    if not folder.is_dir():
        return
    for directory, dirs, files in os.walk(folder):
        directory = Path(directory)
        dirs.sort()
        if RECORD not in files:
            continue
        paths = [directory / p for p in recorded(directory)]
        for path in reversed(paths):
            _remove_file(path)
        for parent in {directory} | {p.parent for p in paths}:
            for leftover in parent.glob(".*") if parent.is_dir() else ():
                if is_temporary(leftover.name):
                    _remove(leftover)
        (directory / RECORD).write_text("", encoding="utf-8")


def _remove_file(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()


def discard(path: str | Path) -> None:
    """Delete the file ``path`` if a record of d4rt's lists it; leave anything else."""
    if is_recorded(path):
        _remove_file(Path(path))


@contextmanager
def recorded_in(folder: str | Path) -> Iterator[Path]:
    """Within the block, every :func:`atomic_path` under ``folder`` is recorded in
    ``folder``'s :data:`RECORD` before it is written, and one that would replace a file no
    record lists (the user's) is refused with a ValueError naming it. The innermost block's
    folder records. One writer per folder is assumed (``d4rt.io.folders.claim``): each record
    is read once."""
    state = _recording.get()
    if state is not None and state[0] == Path(folder).absolute():
        yield Path(folder)  # already recorded, by an enclosing block
        return
    token = _recording.set((Path(folder).absolute(), {}))
    try:
        yield Path(folder)
    finally:
        _recording.reset(token)


def recording(path: str | Path) -> bool:
    """Whether writes to ``path`` are recorded now: it lies under an enclosing
    :func:`recorded_in` block's folder."""
    state = _recording.get()
    return state is not None and Path(path).absolute().is_relative_to(state[0])


def check_writable(path: str | Path, cache: dict[Path, set[str]] | None = None) -> None:
    """ValueError when writing ``path`` would replace a file d4rt did not write."""
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not is_recorded(path, cache):
        raise ValueError(f"refusing to replace {path}: d4rt did not write it (no {RECORD} lists it); move it, "
                         "or choose another output folder")


def _claim_file(path: Path) -> None:
    """Inside :func:`recorded_in`: refuse to replace a file of the user's, record ``path``."""
    state = _recording.get()
    path = path.absolute()
    if state is None or not path.is_relative_to(state[0]):
        return
    root, cache = state
    check_writable(path, cache)
    if not is_recorded(path, cache):
        relative = path.relative_to(root).as_posix()
        _append(root, [relative])
        cache.setdefault(root, set(recorded(root))).add(relative)
