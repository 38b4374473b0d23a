"""safetensors weight files read safely: every malformed file is a ValueError naming it."""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file


def read_safetensors(path: str | Path) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, memory-mapped; a ValueError naming the file when
    it is not a valid one."""
    try:
        return load_file(str(path))
    except SafetensorError as err:
        raise ValueError(f"cannot read weights {path}: not a valid safetensors file ({err})") from None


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
        header, data_start = _safetensors_header(f, path)
        for name, (tensor_dtype, shape, start, stop) in sorted(header.items(), key=lambda item: item[1][2]):
            f.seek(data_start + start)
            raw = bytearray(f.read(stop - start))
            tensor = torch.frombuffer(raw, dtype=tensor_dtype) if raw else torch.empty(0, dtype=tensor_dtype)
            tensor = tensor.reshape(shape)
            out[name] = tensor.to(dtype) if tensor.is_floating_point() else tensor
    return out


def _safetensors_header(f, path) -> tuple[dict[str, tuple[torch.dtype, list[int], int, int]], int]:
    """{name: (dtype, shape, start, stop)} of a safetensors file and where its data begins;
    a ValueError naming the file for anything a valid file cannot hold."""
    file_size = os.fstat(f.fileno()).st_size

    def bad(reason: str) -> ValueError:
        return ValueError(f"cannot read weights {path}: not a valid safetensors file ({reason})")

    prefix = f.read(8)
    if len(prefix) < 8:
        raise bad("shorter than its 8-byte header length")
    (size,) = struct.unpack("<Q", prefix)
    if size > file_size - 8:
        raise bad(f"header of {size} bytes in a file of {file_size}")
    try:
        header = json.loads(f.read(size))
    except (UnicodeDecodeError, ValueError):
        raise bad("its header is not JSON") from None
    if not isinstance(header, dict):
        raise bad("its header is not a mapping")
    header.pop("__metadata__", None)
    out, data_size = {}, file_size - 8 - size
    for name, info in header.items():
        try:
            tensor_dtype = _SAFETENSORS_DTYPES[info["dtype"]]
            shape = [int(n) for n in info["shape"]]
            start, stop = (int(n) for n in info["data_offsets"])
        except (KeyError, TypeError, ValueError):
            raise bad(f"tensor {name!r} lacks a known dtype, a shape or its data_offsets") from None
        count = math.prod(shape)
        if min(shape, default=0) < 0 or not 0 <= start <= stop <= data_size or \
                stop - start != count * tensor_dtype.itemsize:
            raise bad(f"tensor {name!r}: shape {shape} and offsets [{start}, {stop}) do not fit the file")
        out[name] = (tensor_dtype, shape, start, stop)
    return out, 8 + size
