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


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (Linux /proc/cpuinfo; empty elsewhere)."""
    try:
        with open("/proc/cpuinfo") as f:
            return frozenset(next((line for line in f if line.startswith("flags")), "").split()[2:])
    except OSError:
        return frozenset()


#: CPU flags of fast bf16 matmuls, and of fast int8 ones (VNNI dot products, AMX tiles)
BF16_FLAGS = ("amx_bf16", "avx512_bf16")
INT8_FLAGS = ("amx_int8", "avx512_vnni", "avx_vnni")


def fast_kinds(device: torch.device) -> tuple[str, ...]:
    """The reduced precisions the hardware of ``device`` runs faster than float32: "bf16" on
    CUDA GPUs with bf16 and on CPUs with AMX-BF16 or AVX512-BF16, "int8" on CPUs with AMX-INT8,
    AVX512-VNNI or AVX-VNNI (elsewhere bf16 is emulated and int8 has no fast dot product)."""
    if device.type == "cuda":
        return ("bf16",) if torch.cuda.is_bf16_supported() else ()
    flags = cpu_flags()
    return tuple(kind for kind, wanted in (("bf16", BF16_FLAGS), ("int8", INT8_FLAGS))
                 if any(flag in flags for flag in wanted))


def machine_name(device: torch.device) -> str:
    """What this machine's speeds depend on, for caches: the GPU's name, or the CPU's model
    name and its fast-precision flags, and the torch version."""
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
    else:
        try:
            with open("/proc/cpuinfo") as f:
                name = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "cpu")
        except OSError:
            name = "cpu"
        name = " ".join([name, *sorted(cpu_flags() & {*BF16_FLAGS, *INT8_FLAGS})])
    return f"{device.type}: {name}; torch {torch.__version__}"


def default_autocast(device: torch.device) -> bool:
    """Whether bf16 autocast is the fast path on ``device`` (:func:`fast_kinds`)."""
    return "bf16" in fast_kinds(device)
