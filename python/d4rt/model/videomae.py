"""Initialise our encoder from a VideoMAE / VideoMAE-v2 checkpoint (paper appendix: the
most valuable ablation).

Two layouts are read: the Hugging Face ``transformers`` VideoMAE format (a folder with
``config.json`` + ``model.safetensors`` / ``pytorch_model.bin``, or the weights file;
``videomae.`` prefixes of the task models stripped) and the original repositories' ``.pth``
(``patch_embed.proj``, ``blocks.i.attn.qkv`` + ``q_bias``/``v_bias``, ``norm``; the
``encoder.`` prefix of pre-training checkpoints stripped). Both are first renamed to the
original layout, then mapped onto ours:

- patch embedding: VideoMAE reads ImageNet-normalised pixels, we read [0, 1]; the
  normalisation (``mean``, ``std``) is folded exactly into the weights and bias. A
  different patch size is resampled with the pseudo-inverse of bilinear resizing
  (FlexiViT's PI-resize), so a patch upsampled from theirs gives the same response;
- blocks (q, k, v packed; k has no bias in VideoMAE), final norm;
- positions: with ``pos_embed="sincos_flat"`` ours is VideoMAE's fixed sinusoid already;
  with ``"learned_factorised"`` their table (the checkpoint's ``pos_embed`` or the
  sinusoid of their grid) is split into the least-squares spatial + temporal sum and
  interpolated to our grid.

What does not map (their decoder, head, fc_norm, extra blocks; our aspect token, conv
stem, ...) is listed in the returned :class:`InitReport`.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .embeddings import resize_table
from .opend4rt import read_state_dict

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
_WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")

# Hugging Face name (regex) -> original layout
_HF_RENAMES = [(re.compile(a + "$"), b) for a, b in [
    (r"embeddings\.patch_embeddings\.projection\.(weight|bias)", r"patch_embed.proj.\1"),
    (r"encoder\.layer\.(\d+)\.attention\.attention\.(query|key|value)\.weight", r"blocks.\1.attn.\2.weight"),
    (r"encoder\.layer\.(\d+)\.attention\.attention\.(query|key|value)\.bias", r"blocks.\1.attn.\2_bias"),
    (r"encoder\.layer\.(\d+)\.attention\.attention\.(q|v)_bias", r"blocks.\1.attn.\2_bias"),
    (r"encoder\.layer\.(\d+)\.attention\.output\.dense\.(weight|bias)", r"blocks.\1.attn.proj.\2"),
    (r"encoder\.layer\.(\d+)\.layernorm_before\.(weight|bias)", r"blocks.\1.norm1.\2"),
    (r"encoder\.layer\.(\d+)\.layernorm_after\.(weight|bias)", r"blocks.\1.norm2.\2"),
    (r"encoder\.layer\.(\d+)\.intermediate\.dense\.(weight|bias)", r"blocks.\1.mlp.fc1.\2"),
    (r"encoder\.layer\.(\d+)\.output\.dense\.(weight|bias)", r"blocks.\1.mlp.fc2.\2"),
    (r"layernorm\.(weight|bias)", r"norm.\1"),
]]
_BIAS_NAMES = {"query": "q", "key": "k", "value": "v"}
# original layout -> ours (inside the encoder), per block
_BLOCK_KEYS = {"norm1.weight": "norm1.weight", "norm1.bias": "norm1.bias",
               "attn.proj.weight": "attn.proj.weight", "attn.proj.bias": "attn.proj.bias",
               "norm2.weight": "norm2.weight", "norm2.bias": "norm2.bias",
               "mlp.fc1.weight": "mlp.fc1.weight", "mlp.fc1.bias": "mlp.fc1.bias",
               "mlp.fc2.weight": "mlp.fc2.weight", "mlp.fc2.bias": "mlp.fc2.bias"}


@dataclass
class InitReport:
    """loaded: our encoder parameters set from the checkpoint; kept: ours left as they
    were (nothing to map from); unused: checkpoint tensors not mapped; notes: conversions
    made (normalisation folding, patch resampling, position fit, differing eps)."""

    source: str
    layout: str
    loaded: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)
    unused: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)


# ---- reading ---------------------------------------------------------------------------------
def read_videomae(path: str | Path, trust_pickle: bool = False) -> tuple[dict, dict, str]:
    """(tensors in the original layout, Hugging Face config or {}, "huggingface" | "original")."""
    path = Path(path)
    hf_config = {}
    if path.is_dir():
        weights = next((path / n for n in _WEIGHT_FILES if (path / n).is_file()), None)
        if weights is None:
            raise ValueError(f"VideoMAE folder {str(path)!r} holds none of {_WEIGHT_FILES}")
        if (path / "config.json").is_file():
            hf_config = json.loads((path / "config.json").read_text())
        path = weights
    elif (path.parent / "config.json").is_file():
        hf_config = json.loads((path.parent / "config.json").read_text())
    state = read_state_dict(path, trust_pickle=trust_pickle)
    if any(".attention.attention." in k for k in state):
        return _from_huggingface(state), hf_config, "huggingface"
    if any(re.match(r"(encoder\.)?blocks\.0\.attn\.qkv\.weight$", k) for k in state):
        prefixed = any(k.startswith("encoder.blocks.") for k in state)
        return ({k.removeprefix("encoder.") if prefixed else k: v for k, v in state.items()}, {}, "original")
    raise ValueError(f"{str(path)!r} is neither a Hugging Face VideoMAE checkpoint (encoder.layer.N."
                     "attention.attention.*) nor an original VideoMAE .pth (blocks.N.attn.qkv.*)")


def _from_huggingface(state: dict) -> dict:
    out, qkv = {}, {}
    for key, value in state.items():
        key = key.removeprefix("videomae.")
        for pattern, repl in _HF_RENAMES:
            if pattern.match(key):
                new = pattern.sub(repl, key)
                part = re.match(r"blocks\.(\d+)\.attn\.(query|key|value)\.weight$", new)
                if part:
                    qkv.setdefault(part.group(1), {})[part.group(2)] = value
                else:
                    for long, short in _BIAS_NAMES.items():
                        new = new.replace(f"attn.{long}_bias", f"attn.{short}_bias")
                    out[new] = value
                break
        else:
            out[key] = value  # not part of the encoder (decoder, head, ...): reported unused
    for i, parts in qkv.items():
        out[f"blocks.{i}.attn.qkv.weight"] = torch.cat([parts["query"], parts["key"], parts["value"]])
    return out


# ---- conversions -----------------------------------------------------------------------------
def fold_normalisation(weight: torch.Tensor, bias: torch.Tensor, mean, std) -> tuple[torch.Tensor, torch.Tensor]:
    """Conv weights (C, 3, ...) and bias (C,) for [0, 1] inputs from ones for (x - mean) / std."""
    m = torch.tensor(mean, dtype=torch.float64).view(1, 3, *[1] * (weight.dim() - 2))
    s = torch.tensor(std, dtype=torch.float64).view_as(m)
    w = weight.double() / s
    b = bias.double() - (w * m).flatten(1).sum(1)
    return w.to(weight.dtype), b.to(bias.dtype)


def resize_patch_kernel(weight: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """PI-resize (FlexiViT) of conv kernels (..., p, q) to (..., *size): the new kernel's
    response to a bilinearly resized patch equals the old kernel's response to the patch."""
    p, q = weight.shape[-2:]
    if (p, q) == tuple(size):
        return weight
    basis = torch.eye(p * q, dtype=torch.float64).view(p * q, 1, p, q)
    resize = F.interpolate(basis, size=size, mode="bilinear", align_corners=False)  # (pq, 1, h, w)
    B = resize.reshape(p * q, -1).T  # resized patch = B @ patch
    new = torch.linalg.pinv(B.T) @ weight.double().reshape(-1, p * q).T
    return new.T.reshape(*weight.shape[:-2], *size).to(weight.dtype)


def sinusoid_table(n: int, dim: int) -> torch.Tensor:
    """(n, dim) VideoMAE's fixed table: sin / cos of p / 10000^(2⌊j/2⌋/dim), in float64."""
    pos = torch.arange(n, dtype=torch.float64)[:, None]
    j = torch.arange(dim, dtype=torch.float64)
    angle = pos / torch.pow(10000.0, 2 * torch.div(j, 2, rounding_mode="floor") / dim)
    return torch.where(j.long() % 2 == 0, torch.sin(angle), torch.cos(angle))


def factorise_positions(table: torch.Tensor, grid: tuple[int, int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares spatial (H, W, C) + temporal (T, C) split of a (T·H·W, C) table."""
    t = table.double().reshape(*grid, -1)
    spatial = t.mean(0)
    temporal = t.mean((1, 2)) - t.mean((0, 1, 2))
    return spatial, temporal


# ---- mapping ---------------------------------------------------------------------------------
def load_videomae(model, path: str | Path, *, mean=IMAGENET_MEAN, std=IMAGENET_STD,
                  num_frames: int = 16, image_size: int = 224, trust_pickle: bool = False) -> InitReport:
    """Set ``model``'s encoder (a D4RT or its Encoder) from a VideoMAE checkpoint at ``path``.

    mean, std: the input normalisation the checkpoint was trained with (ImageNet's).
    num_frames, image_size: the checkpoint's input, giving its position grid, when no
      Hugging Face config.json says (the original .pth files; defaults: 16 frames, 224²).
    Returns what was loaded, kept and left unused. Raises ValueError when widths, MLP
    sizes or the tubelet length differ.
    """
    encoder = getattr(model, "encoder", model)
    cfg = encoder.cfg
    state, hf, layout = read_videomae(path, trust_pickle=trust_pickle)
    report = InitReport(source=str(path), layout=layout)
    used: set[str] = set()
    ours: dict[str, torch.Tensor] = {}

    w, b = state["patch_embed.proj.weight"], state["patch_embed.proj.bias"]
    used |= {"patch_embed.proj.weight", "patch_embed.proj.bias"}
    if w.shape[0] != cfg.enc_dim:
        raise ValueError(f"VideoMAE width {w.shape[0]} != our enc_dim {cfg.enc_dim}; choose a matching preset")
    if w.shape[2] != cfg.tubelet[0]:
        raise ValueError(f"VideoMAE tubelet length {w.shape[2]} != our tubelet {cfg.tubelet}")
    w, b = fold_normalisation(w, b, mean, std)
    report.notes.append(f"input normalisation mean={list(mean)} std={list(std)} folded into the patch embedding")
    if tuple(w.shape[3:]) != cfg.tubelet[1:]:
        report.notes.append(f"patch {tuple(w.shape[3:])} PI-resized to {cfg.tubelet[1:]}")
        w = resize_patch_kernel(w, cfg.tubelet[1:])
    ours["patch_embed.weight"], ours["patch_embed.bias"] = w, b

    depth = len({k.split(".")[1] for k in state if k.startswith("blocks.")})
    for i in range(min(depth, cfg.enc_depth)):
        src = f"blocks.{i}."
        for theirs, mine in _BLOCK_KEYS.items():
            ours[f"blocks.{i}.{mine}"] = state[src + theirs]
            used.add(src + theirs)
        qkv = state[src + "attn.qkv.weight"]
        used.add(src + "attn.qkv.weight")
        if qkv.shape != (3 * cfg.enc_dim, cfg.enc_dim) or state[src + "mlp.fc1.weight"].shape[0] != cfg.enc_mlp_dim:
            raise ValueError(f"VideoMAE block {i} shapes (qkv {tuple(qkv.shape)}, mlp "
                             f"{state[src + 'mlp.fc1.weight'].shape[0]}) do not match our encoder "
                             f"({cfg.enc_dim} wide, mlp {cfg.enc_mlp_dim})")
        ours[f"blocks.{i}.attn.qkv.weight"] = qkv
        if src + "attn.qkv.bias" in state:
            ours[f"blocks.{i}.attn.qkv.bias"] = state[src + "attn.qkv.bias"]
            used.add(src + "attn.qkv.bias")
        else:
            parts = []
            for name in ("q", "k", "v"):
                key = f"{src}attn.{name}_bias"
                parts.append(state.get(key, torch.zeros(cfg.enc_dim, dtype=qkv.dtype)))
                used.add(key)
            ours[f"blocks.{i}.attn.qkv.bias"] = torch.cat(parts)
    if depth != cfg.enc_depth:
        report.notes.append(f"checkpoint has {depth} blocks, our encoder {cfg.enc_depth}: "
                            f"the first {min(depth, cfg.enc_depth)} are loaded")
    if "norm.weight" in state:
        ours["norm.weight"], ours["norm.bias"] = state["norm.weight"], state["norm.bias"]
        used |= {"norm.weight", "norm.bias"}

    if cfg.pos_embed == "learned_factorised":
        frames = int(hf.get("num_frames", num_frames))
        size = int(hf.get("image_size", image_size))
        patch = int(hf.get("patch_size", state["patch_embed.proj.weight"].shape[-1]))
        grid = (frames // cfg.tubelet[0], size // patch, size // patch)
        if "pos_embed" in state:
            table = state["pos_embed"].reshape(-1, cfg.enc_dim)
            used.add("pos_embed")
        else:
            table = sinusoid_table(int(np.prod(grid)), cfg.enc_dim)
        if table.shape[0] != int(np.prod(grid)):
            raise ValueError(f"VideoMAE position table has {table.shape[0]} rows, not the {grid} grid of "
                             f"num_frames={frames}, image_size={size}: pass the checkpoint's num_frames/image_size")
        spatial, temporal = factorise_positions(table, grid)
        ours["pos.spatial"] = resize_table(spatial, encoder.pos.spatial.shape).float()
        ours["pos.temporal"] = resize_table(temporal, encoder.pos.temporal.shape).float()
        report.notes.append(f"positions of the {grid} grid split into spatial + temporal and resized to "
                            f"{tuple(encoder.pos.spatial.shape[:2])} x {encoder.pos.temporal.shape[0]}")
    elif "pos_embed" in state:
        report.notes.append("the checkpoint's learned pos_embed is unused: our pos_embed is sincos_flat")
    eps = hf.get("layer_norm_eps")
    if eps is not None and eps != cfg.layer_norm_eps:
        report.notes.append(f"checkpoint LayerNorm eps {eps}, ours {cfg.layer_norm_eps}")

    mine = encoder.state_dict()
    with torch.no_grad():
        for key, value in ours.items():
            mine[key].copy_(value.to(mine[key].dtype))
    prefix = "encoder." if encoder is not model else ""
    report.loaded = sorted(prefix + k for k in ours)
    report.kept = sorted(prefix + k for k in mine if k not in ours)
    report.unused = sorted(k for k in state if k not in used)
    return report
