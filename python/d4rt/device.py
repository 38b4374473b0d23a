"""Choosing the device that the model, its scene and decoding run on."""

from __future__ import annotations

import torch

#: what ``device=`` accepts, for error messages
DEVICE_CHOICES = "'auto', 'cpu', 'cuda', 'cuda:N' or a torch.device"


def resolve_device(device=None) -> torch.device:
    """The torch device for ``device``: None or "auto" → CUDA (current GPU) when one is
    available, else the CPU; "cpu"; "cuda" / "cuda:N"; a torch.device. Raises ValueError
    naming the choices for anything else, and for CUDA without a GPU or an index past the
    last GPU."""
    if device is None or device == "auto":
        return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    if isinstance(device, str):
        try:
            device = torch.device(device)
        except RuntimeError:
            raise ValueError(f"device must be {DEVICE_CHOICES}, got {device!r}") from None
    if not isinstance(device, torch.device) or device.type not in ("cpu", "cuda"):
        raise ValueError(f"device must be {DEVICE_CHOICES}, got {device!r}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {str(device)!r} was asked for but CUDA is not available "
                             "here (no GPU or a CPU-only torch); use device='cpu' or 'auto'")
        count = torch.cuda.device_count()
        if device.index is not None and not 0 <= device.index < count:
            raise ValueError(f"device {str(device)!r}: this machine has {count} CUDA device(s) "
                             f"(cuda:0..cuda:{count - 1})")
    return device


def _cpu_has_fast_bf16() -> bool:
    """True when the CPU advertises AMX-BF16 or AVX512-BF16 (Linux /proc/cpuinfo)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "").split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def default_autocast(device: torch.device) -> bool:
    """Whether bf16 autocast is the fast path on ``device``: CUDA GPUs with bf16 support,
    CPUs with AMX or AVX512-BF16 (elsewhere bf16 is emulated and slower than fp32)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return _cpu_has_fast_bf16()
