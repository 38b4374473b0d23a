"""The precision a scene is encoded and decoded in: "fp32"; "bf16" (autocast; the heads,
losses and geometry stay float32); "int8" (the encoder's and decoder's linear layers int8
through torchao, :mod:`d4rt.model.quantize`); or "auto", the fastest of them on this machine
whose answers stay within :data:`DEPTH_BOUND` (mean relative depth) and :data:`POSE_BOUND_DEG`
(largest camera rotation) of fp32's.

"auto" only considers what the hardware runs fast (:func:`d4rt.device.fast_kinds`: bf16 on
CUDA and on CPUs with AMX-BF16 / AVX512-BF16, int8 on CPUs with AMX-INT8 / VNNI when torchao
is installed); where it has none (an AVX2 CPU) fp32 is taken at once. Otherwise a short probe
reconstructs a fixed synthetic clip in fp32 and in each candidate, keeps the candidates within
the bounds and takes the fastest (fp32 included); the outcome is cached per model (a
fingerprint of its config and weights) and machine, in memory and in
``<d4rt cache>/precision.json``, so the probe runs once.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version

import numpy as np
import torch

from d4rt.device import fast_kinds, machine_name
from d4rt.model.d4rt import D4RT
from d4rt.model.hub import cache_dir
from d4rt.model.quantize import int8_available, quantize_int8
from d4rt.types import Reconstruction

PRECISIONS = ("auto", "fp32", "bf16", "int8")
#: the accuracy gate of "auto": mean relative depth error, largest rotation error (degrees)
DEPTH_BOUND = 0.01
POSE_BOUND_DEG = 0.1
#: the probe clip (frames, height, width) and the grid its depth is compared on
PROBE_SIZE, PROBE_GRID = (4, 96, 128), (24, 32)

#: what a probe of one precision gives: its reconstruction of the probe clip and the seconds it took
Measure = Callable[[str], "tuple[Reconstruction, float]"]


@dataclass(frozen=True)
class Choice:
    """The precision picked (``precision``), why (``reason``) and, when "auto" probed, what
    each path measured: ``measured[path] = {"depth": ..., "pose_deg": ..., "seconds": ...}``."""

    precision: str
    reason: str
    measured: dict = field(default_factory=dict)

    @property
    def autocast(self) -> bool:
        return self.precision == "bf16"

    def line(self) -> str:
        """The one line the CLI prints."""
        return f"d4rt: precision {self.precision} ({self.reason})"


def requested(precision: str | None, autocast: bool | None) -> str:
    """The precision asked for by ``precision`` and the older ``autocast`` flag (True: bf16,
    False: fp32 — or int8, which runs with autocast off); ValueError when they disagree."""
    if precision is not None and precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS} or None, got {precision!r}")
    precision = precision or "auto"
    if autocast is None:
        return precision
    if precision == "auto":
        return "bf16" if autocast else "fp32"
    if autocast != (precision == "bf16"):
        raise ValueError(f"autocast={autocast}{'' if autocast else ' (--fp32)'} contradicts precision={precision!r} "
                         "(autocast=True is bf16, False is fp32 or int8): pass one of them")
    return precision


def within_bounds(errors: dict) -> bool:
    """Whether a path's errors against fp32 pass the gate (NaN fails)."""
    return bool(errors["depth"] <= DEPTH_BOUND and errors["pose_deg"] <= POSE_BOUND_DEG)


def errors(reference: Reconstruction, other: Reconstruction) -> dict:
    """{"depth": mean |d − d_ref| / d_ref over the pixels with d_ref > 0, "pose_deg": the
    largest angle of R · R_refᵀ over the frames} of ``other`` against ``reference``."""
    ref, depth = reference.depth, other.depth
    valid = np.isfinite(ref) & (ref > 0)
    rel = np.abs(depth[valid] - ref[valid]) / ref[valid]
    depth_error = float(rel.mean()) if rel.size and np.isfinite(rel).all() else math.inf
    rot = other.world_to_cam[:, :3, :3] @ np.swapaxes(reference.world_to_cam[:, :3, :3], 1, 2)
    cos = np.clip((np.trace(rot, axis1=1, axis2=2) - 1) / 2, -1, 1)
    pose = float(np.degrees(np.arccos(cos)).max()) if np.isfinite(cos).all() else math.inf
    return {"depth": depth_error, "pose_deg": pose}


def probe_video(seed: int = 0) -> np.ndarray:
    """The probe clip (T,H,W,3) uint8 of :data:`PROBE_SIZE`: a smooth multi-scale random
    texture the camera pans across and zooms into, deterministic in ``seed``."""
    frames, height, width = PROBE_SIZE
    g = torch.Generator().manual_seed(seed)
    texture = sum(torch.nn.functional.interpolate(torch.rand(1, 3, s, s, generator=g), size=(256, 256),
                                                  mode="bicubic", align_corners=False) / k
                  for k, s in ((1, 4), (2, 16), (4, 64)))
    texture = (texture - texture.min()) / (texture.max() - texture.min())
    clip = []
    for t in range(frames):
        y0, x0, scale = 40 + 4 * t, 30 + 6 * t, 1 - 0.03 * t
        crop = texture[..., y0:y0 + int(160 * scale), x0:x0 + int(200 * scale)]
        clip.append(torch.nn.functional.interpolate(crop, size=(height, width), mode="bilinear")[0])
    return (torch.stack(clip).permute(0, 2, 3, 1) * 255).round().clamp(0, 255).to(torch.uint8).numpy()


def fingerprint(model: D4RT) -> str:
    """A hash of the model's config and weights (shapes, dtypes and up to 1024 evenly spaced
    values of every tensor): another model is never taken for it, and reading it is cheap."""
    h = hashlib.sha256(json.dumps(model.config.to_dict(), sort_keys=True, default=str).encode())
    for name, tensor in model.state_dict().items():
        flat = tensor.detach().reshape(-1)
        sample = flat[:: max(1, flat.numel() // 1024)].float().cpu().numpy()
        h.update(f"{name}{tuple(tensor.shape)}{tensor.dtype}".encode())
        h.update(sample.tobytes())
    return h.hexdigest()[:32]


def pick(measured: dict) -> tuple[str, str]:
    """(precision, reason): the fastest of the paths of ``measured`` (fp32 always among
    them) within the bounds."""
    passing = {p: m for p, m in measured.items() if p == "fp32" or within_bounds(m)}
    best = min(passing, key=lambda p: measured[p]["seconds"])
    notes = [f"{p} {m['seconds']:.2f} s" + ("" if p == "fp32" else
             f", depth {m['depth']:.2%}, pose {m['pose_deg']:.3f}°" + ("" if p in passing else " OUT of bounds"))
             for p, m in measured.items()]
    return best, "auto, probed: " + "; ".join(notes)


_memory: dict[str, Choice] = {}
_int8_models: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_int8_copies: weakref.WeakSet = weakref.WeakSet()


def cache_file():
    return cache_dir() / "precision.json"


def _cache_key(model: D4RT, device: torch.device) -> str:
    ao = "torchao " + _installed_version("torchao")
    return f"{fingerprint(model)} | {machine_name(device)} | {ao} | {DEPTH_BOUND} {POSE_BOUND_DEG} {PROBE_SIZE}"


def _installed_version(package: str) -> str:
    """``package``'s installed version, or "none"."""
    try:
        return version(package)
    except PackageNotFoundError:
        return "none"


def _read_cache() -> dict:
    try:
        return json.loads(cache_file().read_text())
    except (OSError, ValueError):
        return {}


def _write_cache(key: str, choice: Choice) -> None:
    path = cache_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        entries = _read_cache() | {key: {"precision": choice.precision, "reason": choice.reason,
                                         "measured": choice.measured}}
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(entries, indent=1))
        os.replace(tmp, path)
    except OSError:  # a read-only cache only costs a probe next time
        pass


def choose(model, device: torch.device | None, precision: str | None = None, autocast: bool | None = None,
           measure: Measure | None = None) -> Choice:
    """The precision ``model`` runs in on ``device`` (see the module): what was asked for, or
    under "auto" the hardware's fast paths gated by a probe (``measure``), cached. A model
    that is not a D4RT (a test oracle; ``device`` None: one without a device, taken to run
    bf16 fast) is not probed and cannot be int8."""
    asked = requested(precision, autocast)
    if asked != "auto":
        if asked == "int8" and not isinstance(model, D4RT):
            raise ValueError(f"precision='int8' quantizes a D4RT's linear layers; got a {type(model).__name__}")
        return Choice(asked, "asked for")
    kinds = [k for k in (fast_kinds(device) if device is not None else ("bf16",)) if k != "int8" or int8_available()]
    if not kinds:
        what = ("this GPU has no bf16" if device.type == "cuda" else
                "this CPU has no AMX-BF16/AVX512-BF16 (bf16 is emulated) and no AMX-INT8/VNNI or no torchao (int8 "
                "has no fast path)")
        return Choice("fp32", f"auto: {what}")
    if not isinstance(model, D4RT) or measure is None:
        kind = "bf16" if "bf16" in kinds else "fp32"
        return Choice(kind, "auto: the device's fast path (not a D4RT: not probed)")
    key = _cache_key(model, device)
    if key in _memory:
        return _memory[key]
    stored = _read_cache().get(key)
    if stored is not None:
        choice = Choice(stored["precision"], stored["reason"] + " (cached)", stored["measured"])
    else:
        reference, seconds = measure("fp32")
        measured = {"fp32": {"depth": 0.0, "pose_deg": 0.0, "seconds": seconds}}
        for kind in kinds:
            rec, seconds = measure(kind)
            measured[kind] = {**errors(reference, rec), "seconds": seconds}
        choice = Choice(*pick(measured), measured)
        _write_cache(key, choice)
    _memory[key] = choice
    return choice


def model_for(model, precision: str):
    """The model that runs ``precision``: an int8 copy of ``model`` (made once per model and
    kept while it lives), else ``model`` itself."""
    if precision != "int8" or model in _int8_copies:
        return model
    if model not in _int8_models:
        _int8_models[model] = quantize_int8(model)
        _int8_copies.add(_int8_models[model])
    return _int8_models[model]
