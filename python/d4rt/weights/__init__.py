"""The embedded default checkpoint (a small model trained on synthetic scenes; see README).

Folder ``default/`` holds ``model.safetensors`` + ``config.json`` (D4RT.save_pretrained),
the training log and the exact command that produced it.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

DEFAULT_DIR = Path(__file__).resolve().parent / "default"


def load_default(device=None):
    """The embedded default D4RT, in eval mode, on ``device`` (None/"auto": CUDA when
    available, else the CPU); loaded once per process and device."""
    from d4rt.device import resolve_device

    return _load(str(resolve_device(device)))


def load_model(name_or_path: str | None, device=None):
    """The model a command's ``--model`` names (None: the embedded default) on ``device``."""
    if name_or_path is None:
        return load_default(device)
    from d4rt.device import resolve_device
    from d4rt.model import D4RT

    return D4RT.from_pretrained(name_or_path, device=resolve_device(device))


@lru_cache(maxsize=4)
def _load(device: str):
    from d4rt.model import D4RT

    if not (DEFAULT_DIR / "model.safetensors").is_file():
        raise FileNotFoundError(f"the embedded checkpoint is missing from {DEFAULT_DIR}; "
                                "reinstall d4rt or pass model=D4RT.from_pretrained(path)")
    return D4RT.from_pretrained(DEFAULT_DIR, device=device)
