"""Loading a D4RT by name or path (``D4RT.from_pretrained``).

Weights are memory-mapped (safetensors, or a zip-format torch checkpoint) and assigned to
a model built on the meta device, so loading holds about one copy of the weights (the
mapped file) instead of a random initialisation plus a copy. A Hub OpenD4RT checkpoint
is converted once and the d4rt folder cached beside the download (``d4rt.model.hub``).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import torch
from safetensors.torch import load_file

from d4rt.device import resolve_device

from . import hub
from .config import D4RTConfig
from .d4rt import CONFIG_NAME, D4RT, WEIGHTS_NAME, check_dtype
from .opend4rt import convert_opend4rt, from_opend4rt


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
    path = directory / WEIGHTS_NAME
    if dtype is None:
        return D4RT.from_state_dict(config, load_file(str(path)))
    check_dtype(dtype)
    return D4RT.from_state_dict(config, read_safetensors_as(path, dtype), dtype)


#: safetensors dtype names -> torch dtypes
_SAFETENSORS_DTYPES = {"F64": torch.float64, "F32": torch.float32, "F16": torch.float16,
                       "BF16": torch.bfloat16, "I64": torch.int64, "I32": torch.int32,
                       "I16": torch.int16, "I8": torch.int8, "U8": torch.uint8, "BOOL": torch.bool}


def read_safetensors_as(path: str | Path, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """A safetensors file read tensor by tensor with plain reads (no mapping), each floating
    tensor cast to ``dtype`` before the next is read: peak memory is the cast weights plus
    the largest tensor (a mapped file would stay resident beside the cast copy)."""
    out = {}
    with open(path, "rb") as f:
        (size,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(size))
        header.pop("__metadata__", None)
        for name, info in sorted(header.items(), key=lambda item: item[1]["data_offsets"][0]):
            start, stop = info["data_offsets"]
            f.seek(8 + size + start)
            raw = bytearray(f.read(stop - start))
            tensor = torch.frombuffer(raw, dtype=_SAFETENSORS_DTYPES[info["dtype"]]) if raw else \
                torch.empty(0, dtype=_SAFETENSORS_DTYPES[info["dtype"]])
            tensor = tensor.reshape(info["shape"])
            out[name] = tensor.to(dtype) if tensor.is_floating_point() else tensor
    return out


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
