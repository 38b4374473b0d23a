"""Model weights by name: known releases, local paths and Hugging Face Hub repositories.

``resolve(name_or_path)`` turns what a user typed into files on disk (a :class:`Source`);
Hub files go through ``huggingface_hub`` (its cache, ``HF_HUB_OFFLINE``, revisions,
resumable downloads), imported only when needed (``pip install "d4rt-recon[hub]"``). Every Hub
file is checked against the hash the Hub names it by (its cache blob name: sha256 for
large files, git's blob sha1 for small ones) before use; a corrupt file is removed and
fetched again, never loaded. The d4rt conversion of a Hub OpenD4RT checkpoint is cached
in ``<hub cache>/models--org--name/d4rt/``, beside the download, so ``hf cache delete``
removes both.
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from d4rt.extras import require

D4RT_FILES = ("config.json", "model.safetensors")
OPEND4RT_FILES = ("opend4rt.ckpt", "model.yaml")  # the names of OpenD4RT's releases
CHECKPOINT_SUFFIXES = (".ckpt", ".pth", ".pt", ".bin", ".safetensors")
#: org/name[/folder...]: Hub names (letters, digits, - _ .; no "--" or ".." and not ending in
#: - or .) and folders that never climb ("." and ".." refused)
_NAME = r"[A-Za-z0-9](?:[\w.-]*[A-Za-z0-9_])?"
_REPO = re.compile(rf"^(?!.*(?:--|\.\.))({_NAME}/{_NAME})((?:/[\w-][\w.-]*)*)$")


@dataclass(frozen=True)
class Release:
    """A known released checkpoint: ``folder``/opend4rt.ckpt + model.yaml in ``repo_id``."""

    name: str
    repo_id: str
    folder: str
    frames: int
    download_gb: float  # approximate: the .ckpt is a training checkpoint (weights + Adam state)
    description: str

    @property
    def files(self) -> tuple[str, str]:
        return tuple(f"{self.folder}/{name}" for name in OPEND4RT_FILES)


# Repository and file names from OpenD4RT's README (github.com/Lijiaxin0111/Open-d4rt,
# "Checkpoint Zoo" / "Checkpoint Download"); no sha256 is published: the Hub's own hash is checked.
RELEASES = {
    r.name: r
    for r in (
        Release("opend4rt-32", "Lijiaxin0111/OpenD4RT", "checkpoints/OpenD4RT_32CLIP_9Dataset_NoAUG",
                32, 14.0, "OpenD4RT 32-frame (9 datasets), 1.16 B parameters"),
        Release("opend4rt-48", "Lijiaxin0111/OpenD4RT", "checkpoints/OpenD4RT_48CLIP_9Mix_NoCropAUG",
                48, 14.0, "OpenD4RT 48-frame (9Mix, fine-tuned from 32), 1.16 B parameters"),
    )
}


@dataclass(frozen=True)
class Source:
    """A model's files on disk. format "d4rt": ``path`` is a ``save_pretrained`` folder;
    "opend4rt": ``path`` is the checkpoint, ``config`` its model.yaml (None: found beside
    it), ``converted`` the folder caching its d4rt conversion (None for local files)."""

    format: str
    path: Path
    config: Path | None = None
    converted: Path | None = None


def is_d4rt_dir(path: Path) -> bool:
    return all((path / name).is_file() for name in D4RT_FILES)


def resolve(name_or_path: str | Path, revision: str | None = None) -> Source:
    """Files of a local folder/checkpoint, a known name or a Hub repo id "org/name[/folder]"
    (a d4rt folder there, else opend4rt.ckpt + model.yaml; or ".../file.ckpt")."""
    if not isinstance(name_or_path, (str, Path)) or not str(name_or_path):
        raise ValueError(f"name_or_path must be a path, a known name or a Hub repo id, got {name_or_path!r}")
    if revision is not None and not (isinstance(revision, str) and revision):
        raise ValueError(f"revision must be a branch, tag or commit (str) or None, got {revision!r}")
    path = Path(name_or_path).expanduser()
    if path.exists():
        if revision is not None:
            raise ValueError(f"revision={revision!r} applies to Hub names, but {path} is a local path")
        return _local(path)
    text = str(name_or_path)
    if text in RELEASES:
        release = RELEASES[text]
        return _from_hub(release.repo_id, release.folder, revision, text, release=True)
    match = _REPO.match(text)
    if match is None:
        raise ValueError(
            f"model {text!r} is not a D4RT checkpoint: not an existing path, a known name "
            f"({', '.join(RELEASES)}) or a Hub repo id 'org/name[/folder]'"
        )
    return _from_hub(match.group(1), match.group(2).strip("/"), revision, text)


def _local(path: Path) -> Source:
    if path.is_file():
        return Source("opend4rt", path)
    if is_d4rt_dir(path):
        return Source("d4rt", path)
    if (path / OPEND4RT_FILES[0]).is_file():
        return Source("opend4rt", path / OPEND4RT_FILES[0])
    raise ValueError(
        f"{path} is not a D4RT checkpoint: it holds neither {' + '.join(D4RT_FILES)} nor an "
        f"OpenD4RT {OPEND4RT_FILES[0]}"
    )


def hub():
    """The huggingface_hub module, or a one-line ImportError saying what to install."""
    for module in ("huggingface_hub.constants", "huggingface_hub.errors"):
        require(module, "hub", "loading models by name")
    return require("huggingface_hub", "hub", "loading models by name")


def _from_hub(repo_id: str, sub: str, revision: str | None, text: str, release: bool = False) -> Source:
    """Fetch a d4rt folder (unless ``release``: known OpenD4RT files), else an OpenD4RT
    checkpoint and its model.yaml, from ``sub`` (a folder or a checkpoint file) of a repo."""
    hf = hub()
    missing = hf.errors.EntryNotFoundError  # includes LocalEntryNotFoundError (offline, not cached)
    join = (lambda name: f"{sub}/{name}") if sub else (lambda name: name)
    try:
        if sub.endswith(CHECKPOINT_SUFFIXES):
            ckpt_name = sub
            config_name = "/".join((*Path(sub).parts[:-1], OPEND4RT_FILES[1]))
        else:
            if not release:
                try:
                    files = [fetch(repo_id, join(name), revision) for name in D4RT_FILES]
                    return Source("d4rt", files[0].parent)
                except missing:
                    pass
            ckpt_name, config_name = (join(name) for name in OPEND4RT_FILES)
        config = fetch(repo_id, config_name, revision)
        ckpt = fetch(repo_id, ckpt_name, revision)
    except missing as err:
        offline = ", HF_HUB_OFFLINE is set and it is not cached" if hf.constants.HF_HUB_OFFLINE else ""
        raise ValueError(f"model {text!r}: no d4rt ({' + '.join(D4RT_FILES)}) or OpenD4RT "
                         f"({' + '.join(OPEND4RT_FILES)}) checkpoint in Hub repo {repo_id}"
                         f"{'/' + sub if sub else ''} ({type(err).__name__}{offline})") from None
    except (hf.errors.RepositoryNotFoundError, hf.errors.RevisionNotFoundError) as err:
        raise ValueError(f"model {text!r}: {type(err).__name__} for Hub repo {repo_id} "
                         f"(revision {revision or 'main'})") from None
    return Source("opend4rt", ckpt, config, _converted(ckpt, ckpt_name, config))


def fetch(repo_id: str, filename: str, revision: str | None = None) -> Path:
    """Download (or find in the cache) one Hub file, verified against its hash; a corrupt
    copy is removed and fetched again. Raises ValueError if it cannot be made whole."""
    hf = hub()
    path = Path(hf.hf_hub_download(repo_id, filename, revision=revision))
    if _verified(path, filename):
        return path
    _discard(path)
    where = f"{repo_id}/{filename}"
    if hf.constants.HF_HUB_OFFLINE:
        raise ValueError(f"the cached {where} was corrupt (hash mismatch) and is removed; "
                         "HF_HUB_OFFLINE is set, so it cannot be fetched again: rerun online")
    path = Path(hf.hf_hub_download(repo_id, filename, revision=revision, force_download=True))
    if not _verified(path, filename):
        _discard(path)
        raise ValueError(f"{where} failed its hash check after a fresh download; removed it")
    return path


def is_cached(repo_id: str, filename: str, revision: str | None = None) -> bool:
    """Whether the Hub cache holds ``filename`` of ``repo_id`` (no network)."""
    return isinstance(hub().try_to_load_from_cache(repo_id, filename, revision=revision), str)


def cache_state(release: Release) -> str:
    """"not cached", "downloaded" or "downloaded + converted" (no network)."""
    if not all(is_cached(release.repo_id, f) for f in release.files):
        return "not cached"
    return "downloaded + converted" if converted_folder(release) else "downloaded"


def converted_folder(release: Release, revision: str | None = None) -> Path | None:
    """The cached d4rt conversion of a known release, or None if it is not cached (no network)."""
    hf = hub()
    paths = [hf.try_to_load_from_cache(release.repo_id, f, revision=revision) for f in release.files]
    if not all(isinstance(p, str) for p in paths):
        return None
    ckpt, config = (Path(p) for p in paths)
    folder = _converted(ckpt, release.files[0], config)
    return folder if is_d4rt_dir(folder) else None


# ---- cache files -------------------------------------------------------------------------
def _repo_folder(pointer: Path, filename: str) -> Path:
    """<cache>/models--org--name of a snapshot file <repo>/snapshots/<commit>/<filename>."""
    return pointer.parents[len(Path(filename).parts) + 1]


def _converted(ckpt: Path, ckpt_name: str, config: Path) -> Path:
    """Folder for the d4rt conversion of this checkpoint + config (keyed by their content)."""
    key = f"{_identity(ckpt)}-{_identity(config)[:12]}"
    return _repo_folder(ckpt, ckpt_name) / "d4rt" / "converted" / key


def _etag(pointer: Path) -> str | None:
    """The blob name (content hash) a snapshot symlink points to; None without symlinks."""
    return Path(os.readlink(pointer)).name if pointer.is_symlink() else None


def _identity(pointer: Path) -> str:
    """A key that changes with the file's content: its etag, else size and mtime."""
    etag = _etag(pointer)
    if etag is not None:
        return etag
    stat = pointer.stat()
    return f"{stat.st_size}-{stat.st_mtime_ns}"


def file_hash(path: Path, kind: str) -> str:
    """Hex digest of a file: "sha256" of its bytes or "git-sha1" (git's blob hash)."""
    if kind == "sha256":
        digest = hashlib.sha256()
    else:
        digest = hashlib.sha1()
        digest.update(b"blob %d\0" % path.stat().st_size)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 24), b""):
            digest.update(block)
    return digest.hexdigest()


def _verified(pointer: Path, filename: str) -> bool:
    """Hash check against the blob name (64 hex: sha256, 40 hex: git sha1); a passed check
    is remembered (size + mtime) so a 14 GB file is hashed once. True if unverifiable."""
    etag = _etag(pointer)
    kind = {64: "sha256", 40: "git-sha1"}.get(len(etag or ""))
    if kind is None or not re.fullmatch(r"[0-9a-f]+", etag):
        return True
    stat = pointer.stat()
    stamp = f"{stat.st_size} {stat.st_mtime_ns}"
    marker = _repo_folder(pointer, filename) / "d4rt" / "verified" / etag
    if marker.is_file() and marker.read_text() == stamp:
        return True
    if file_hash(pointer, kind) != etag:
        return False
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text(stamp)
    return True


def _discard(pointer: Path) -> None:
    """Remove a snapshot file and the blob it points to."""
    blob = pointer.parent / os.readlink(pointer) if pointer.is_symlink() else None
    pointer.unlink(missing_ok=True)
    if blob is not None:
        blob.unlink(missing_ok=True)
