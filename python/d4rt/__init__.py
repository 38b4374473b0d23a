"""d4rt: feed-forward 4D reconstruction of dynamic scenes from one video (arXiv 2512.08924).

Heavy submodules (torch, the model, the pipeline) load lazily on first use, so
``import d4rt`` stays fast and ``import d4rt.geometry`` needs no torch.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> module that defines it (":name" where it is called otherwise there)
_LAZY = {
    "Options": "d4rt.pipeline.options",
    "load": "d4rt.io.export:load_reconstruction",
    "Queries": "d4rt.types",
    "Prediction": "d4rt.types",
    "D4RT": "d4rt.model",
    "encode": "d4rt.pipeline",
    "Scene": "d4rt.pipeline",
    "load_model": "d4rt.model",
    "reconstruct": "d4rt.pipeline",
    "track": "d4rt.pipeline",
    "stream": "d4rt.pipeline.stream",
    "StreamStep": "d4rt.pipeline.stream",
    "Tracks": "d4rt.types",
    "Reconstruction": "d4rt.types",
    "set_num_threads": "d4rt.threads",
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'd4rt' has no attribute {name!r}")
    module, _, attribute = _LAZY[name].partition(":")
    value = getattr(importlib.import_module(module), attribute or name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_LAZY))
