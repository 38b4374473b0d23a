"""Loading a D4RT by name or path (``D4RT.from_pretrained``).

Weights are memory-mapped (safetensors, or a zip-format torch checkpoint) and assigned to
a model built on the meta device, so loading holds about one copy of the weights (the
mapped file) instead of a random initialisation plus a copy. A Hub OpenD4RT checkpoint
is converted once and the d4rt folder cached beside the download (``d4rt.model.hub``).
"""

from __future__ import annotations

from pathlib import Path

import torch

from d4rt.device import resolve_device

from . import hub
from .config import D4RTConfig
from .d4rt import CONFIG_NAME, D4RT, WEIGHTS_NAME, check_dtype
from .opend4rt import convert_opend4rt, from_opend4rt
from .weights_file import read_safetensors


def load(
    name_or_path: str | Path,
    *,
    device: str | torch.device | None = None,
    revision: str | None = None,
    dtype: torch.dtype | None = None,
    **overrides,
) -> D4RT:
    """See ``D4RT.from_pretrained``."""
    device = resolve_device(device)  # checked before anything is downloaded
    source = local_files(name_or_path, revision)
    if source.format == "d4rt":
        model = load_folder(source.path, dtype=dtype, **overrides)
    else:
        model = from_opend4rt(source.path, source.config, dtype=dtype, **overrides)
    return model.to(device)


def local_files(name_or_path: str | Path, revision: str | None = None) -> hub.Source:
    """The files to load: Hub sources downloaded, a Hub OpenD4RT checkpoint converted once."""
    source = hub.resolve(name_or_path, revision)
    if source.format == "opend4rt" and source.converted is not None:
        source = hub.Source("d4rt", converted(source))
    return source


def load_folder(directory: str | Path, *, dtype: torch.dtype | None = None, **overrides) -> D4RT:
    """A model from a ``save_pretrained`` folder (memory-mapped, meta-device build)."""
    directory = Path(directory)
    if not hub.is_d4rt_dir(directory):
        raise ValueError(f"{directory} is not a D4RT checkpoint: {' and '.join(hub.D4RT_FILES)} expected")
    config = D4RTConfig.load(directory / CONFIG_NAME)
    if overrides:
        config = config.replace(**overrides)
    if dtype is not None:
        check_dtype(dtype)
    return D4RT.from_state_dict(config, read_safetensors(directory / WEIGHTS_NAME, dtype), dtype)


def converted(source: hub.Source) -> Path:
    """The cached d4rt folder of a Hub OpenD4RT checkpoint, converting it on first use
    (``save_pretrained`` publishes it atomically, so a killed conversion leaves nothing)."""
    target = source.converted
    if not hub.is_d4rt_dir(target):
        try:
            convert_opend4rt(source.path, target, source.config)
        except OSError:  # another process published it first
            if not hub.is_d4rt_dir(target):
                raise
    return target
