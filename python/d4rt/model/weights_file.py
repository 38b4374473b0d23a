"""safetensors weight files read safely: every malformed file is a ValueError naming it."""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file


def read_safetensors(path: str | Path, dtype: torch.dtype | None = None) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file: memory-mapped as stored (``dtype`` None), or each
    floating tensor cast to ``dtype`` as it is read, so the peak is the cast weights plus
    the largest tensor. A ValueError naming the file when it is not a valid one."""
    try:
        if dtype is None:
            return load_file(str(path))
        with safe_open(str(path), "pt") as f:
            names = list(f.keys())
        out = {}
        for name in names:
            # opened per tensor: the pages a mapping has read stay resident until it is closed
            with safe_open(str(path), "pt") as f:
                tensor = f.get_tensor(name)
            out[name] = tensor.to(dtype) if tensor.is_floating_point() else tensor
        return out
    except SafetensorError as err:
        raise ValueError(f"cannot read weights {path}: not a valid safetensors file ({err})") from None
