"""Videos entering the public API: validated (T, H, W, 3) RGB arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np

MIN_SIDE, MAX_SIDE = 16, 8192


def as_video(video, *, stride: int = 1, max_frames: int | None = None) -> np.ndarray:
    """A validated (T,H,W,3) video: uint8 0..255 or float32 in [0,1].

    ``video`` is a path (video file or folder of frames) or an array/tensor (T,H,W,3).
    """
    from d4rt.data.readers import check_frame_selection, read_video

    check_frame_selection(stride, max_frames)
    if isinstance(video, (str, Path)):
        array = read_video(video, stride=stride, max_frames=max_frames)
    else:
        if hasattr(video, "detach"):  # torch tensor; numpy has no bfloat16 (float16 is widened below anyway)
            video = video.detach().cpu()
            video = (video.float() if str(video.dtype) in ("torch.bfloat16", "torch.float16") else video).numpy()
        if not isinstance(video, np.ndarray):
            raise TypeError(f"video must be a path, numpy array or torch tensor, got {type(video).__name__}")
        array = video[::stride][:max_frames]
    if array.ndim != 4:
        raise ValueError(f"video must have shape (T, H, W, 3), got {array.shape}")
    frames, height, width, channels = array.shape
    if channels != 3:
        kind = {1: "grayscale", 4: "RGBA"}.get(channels, f"{channels}-channel")
        raise ValueError(f"video must be RGB with 3 channels (T, H, W, 3); got a {kind} video {array.shape}")
    if frames < 2:
        raise ValueError(f"video must have at least 2 frames, got {frames}")
    if min(height, width) < MIN_SIDE or max(height, width) > MAX_SIDE:
        raise ValueError(f"video frames must be between {MIN_SIDE} and {MAX_SIDE} pixels a side, got {height}x{width}")
    check_values(array)
    return array if array.dtype == np.uint8 else array.astype(np.float32, copy=False)


def check_values(video) -> None:
    """Raise unless ``video`` (a numpy array or torch tensor, any shape) is uint8, or
    floating point, finite and in [0, 1] — the value contract of every video input."""
    dtype = str(video.dtype).replace("torch.", "")
    if dtype == "uint8":
        return
    if not (dtype.startswith("float") or dtype == "bfloat16"):
        raise TypeError(f"video must be uint8 (0..255) or float in [0, 1], got dtype {dtype}")
    lo, hi = float(video.min()), float(video.max())
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError("video contains NaN or infinite values")
    if lo < 0 or hi > 1:
        raise ValueError(f"float video must lie in [0, 1], got range [{lo:.3g}, {hi:.3g}]")


def to_uint8(video: np.ndarray) -> np.ndarray:
    """uint8 copy of a validated video (floats in [0,1] are rounded)."""
    if video.dtype == np.uint8:
        return video
    return np.round(video * 255).astype(np.uint8)
