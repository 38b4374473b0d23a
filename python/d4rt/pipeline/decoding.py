"""Decoding queries against one encoded scene, batch by batch, with a queries/s bar."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import fields

import numpy as np
import torch
from tqdm.auto import tqdm

from d4rt.types import Prediction, Queries

#: queries per model.decode call: the host holds one such batch of predictions at a time
#: (the model splits it further into memory-bounded batches of ``batch_size``)
STREAM_STEP = 1 << 16


def encode_frames(model, frames: np.ndarray, autocast: bool = True):
    """Encode (T,H,W,3) frames (bf16 autocast unless ``autocast=False``), repeating the last
    one up to a multiple of the model's tubelet length (those frames are never queried)."""
    step = getattr(model.config, "tubelet", (1,))[0]
    extra = -len(frames) % step
    if extra:
        frames = np.concatenate([frames, np.repeat(frames[-1:], extra, axis=0)])
    return model.encode(frames, autocast=autocast)


def query_bar(total: int, desc: str, progress: bool) -> tqdm:
    """A progress bar counting decoded queries (shows queries/s)."""
    return tqdm(total=total, desc=desc, unit="q", unit_scale=True, leave=False,
                disable=not progress or total < STREAM_STEP)


def iter_decode(model, scene, queries: Queries, *, batch_size: int | None = None,
                autocast: bool = True, bar: tqdm | None = None) -> Iterator[tuple[int, Prediction]]:
    """Decode flat queries (M,) ``STREAM_STEP`` at a time; yields (start, float32 CPU
    Prediction of queries[start:start + len]) so callers can write results in place."""
    if queries.t_src.dim() != 1:
        raise ValueError(f"queries must be flat (M,), got batch shape {tuple(queries.shape)}")
    options = {"autocast": autocast} | ({"batch_size": batch_size} if batch_size else {})
    with torch.inference_mode():
        for start in range(0, len(queries), STREAM_STEP):
            part = queries[start:start + STREAM_STEP]
            pred = model.decode(scene, part, **options)
            yield start, Prediction(**{f.name: getattr(pred, f.name).float().cpu()
                                       for f in fields(Prediction)})
            if bar is not None:
                bar.update(len(part))


def decode(model, scene, queries: Queries, *, batch_size: int | None = None,
           autocast: bool = True, progress: bool = True, desc: str = "decoding") -> Prediction:
    """Decode flat queries (M,) into one float32 (M,) Prediction on the CPU (for the small
    query sets of cameras and tracks; maps stream through :func:`iter_decode`)."""
    if len(queries) == 0:
        raise ValueError("queries is empty: nothing to decode")
    with query_bar(len(queries), desc, progress) as bar:
        parts = [p for _, p in iter_decode(model, scene, queries, batch_size=batch_size,
                                           autocast=autocast, bar=bar)]
    return parts[0] if len(parts) == 1 else Prediction.cat(parts)
