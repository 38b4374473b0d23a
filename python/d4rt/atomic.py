"""Publishing files and folders atomically: written under a unique temporary sibling name
(``.<name>.partial-<pid>-<random>``) and renamed into place once complete, so a path that
exists is always a finished result, whenever the writer was killed."""

from __future__ import annotations

import os
import secrets
import shutil
from contextlib import contextmanager
from pathlib import Path


def _sibling(path: Path, tag: str, suffix: str = "") -> Path:
    """A hidden sibling of ``path`` unique to this writer (process id + random)."""
    stem = path.name.removesuffix(suffix)
    return path.with_name(f".{stem}.{tag}-{os.getpid()}-{secrets.token_hex(4)}{suffix}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink()


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary sibling path (same suffix, so writers that go by it still work);
    rename it onto ``path`` only on success, remove it otherwise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _sibling(path, "partial", path.suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        _remove(tmp)


@contextmanager
def atomic_dir(path: str | Path):
    """Yield a new empty temporary sibling folder; on success it takes the place of ``path``
    (an old folder there is renamed aside, the new one renamed in, the old one deleted), on
    failure it is deleted. ``path`` is thus always absent, the old folder or the new one,
    never a part. An old folder holding names the new one does not is refused (ValueError):
    replacing it would lose them."""
    path = Path(path).absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp, old = _sibling(path, "partial"), None
    tmp.mkdir()
    try:
        yield tmp
        if path.exists() or path.is_symlink():
            extra = set(os.listdir(path)) - set(os.listdir(tmp)) if path.is_dir() else {path.name}
            if extra:
                raise ValueError(f"refusing to replace {path}: it holds {sorted(extra)}, which "
                                 "the new folder does not")
            old = _sibling(path, "old")
            path.rename(old)
        tmp.rename(path)
    finally:
        _remove(tmp)
    if old is not None:
        _remove(old)
