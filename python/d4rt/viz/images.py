"""Colour maps, track overlays and a top-down camera-trajectory plot, in numpy + Pillow."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from d4rt.io.video import to_uint8

# perceptually ordered anchors, dark violet -> blue -> green -> yellow (a viridis-like ramp)
_ANCHORS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]],
                    dtype=np.float64)


def color_range(values: np.ndarray, samples: int = 1_000_000) -> tuple[float, float]:
    """The 2nd and 98th percentiles of the finite ``values`` (a strided sample of at most
    ``samples`` of them), the range :func:`colorize` uses; (0, 1) when none is finite."""
    flat = np.asarray(values).reshape(-1)[:: max(1, np.asarray(values).size // samples)]
    flat = flat[np.isfinite(flat)]
    if flat.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(flat.astype(np.float64), [2, 98])
    return float(lo), float(hi)


def colorize(values: np.ndarray, vmin: float | None = None, vmax: float | None = None,
             invert: bool = True) -> np.ndarray:
    """(...,3) uint8 colours of ``values`` (...); non-finite values are black.

    The range defaults to the 2nd–98th percentile of the finite values; with ``invert``
    small values (near depth) are bright.
    """
    values = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    if not finite.any():
        return np.zeros(values.shape + (3,), np.uint8)
    lo, hi = color_range(values) if vmin is None or vmax is None else (vmin, vmax)
    lo, hi = (lo if vmin is None else vmin), (hi if vmax is None else vmax)
    x = np.clip((np.where(finite, values, lo) - lo) / max(hi - lo, 1e-12), 0, 1)
    if invert:
        x = 1 - x
    pos = x * (len(_ANCHORS) - 1)
    i = np.minimum(pos.astype(int), len(_ANCHORS) - 2)
    f = (pos - i)[..., None]
    rgb = _ANCHORS[i] * (1 - f) + _ANCHORS[i + 1] * f
    rgb[~finite] = 0
    return np.round(rgb).astype(np.uint8)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an (H,W,3) uint8 image."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(image, np.uint8)).save(path)
    return path


def track_colors(n: int) -> np.ndarray:
    """(n,3) uint8 distinct colours (golden-ratio hues)."""
    hue = (np.arange(n) * 0.618033988749895) % 1.0
    k = (np.array([5.0, 3.0, 1.0]) + hue[:, None] * 6) % 6
    rgb = 1 - np.clip(np.minimum(k, 4 - k), 0, 1)
    return np.round(255 * (0.25 + 0.75 * rgb)).astype(np.uint8)


def pick_tracks(n: int, most: int) -> np.ndarray:
    """Indices of at most ``most`` of n tracks, evenly spread over their order (a query
    grid stays a sparser grid)."""
    if n <= most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, most).round().astype(int))


def draw_tracks(video: np.ndarray, uv_px: np.ndarray, visibility: np.ndarray, *,
                max_tracks: int | None = None, tail: int = 24, radius: int = 3,
                threshold: float = 0.5) -> Iterator[np.ndarray]:
    """Yield the (H,W,3) uint8 frames of ``video`` with tracks drawn over them, one at a time.

    At most ``max_tracks`` tracks (evenly chosen; default one per 32×32 pixels of the frame,
    from 8 up to 64), each in its own colour, with its path over
    the last ``tail`` frames: solid where the point is visible (probability > threshold),
    thin and faded where it is occluded; the current point is a filled dot when visible,
    a hollow ring when occluded. uv_px (N,T,2) continuous pixels (pixel (i, j) has its
    centre at (i + 0.5, j + 0.5)); visibility (N,T).
    """
    if max_tracks is None:
        max_tracks = int(np.clip(video.shape[1] * video.shape[2] // 32**2, 8, 64))
    keep = pick_tracks(len(uv_px), max_tracks)
    uv_px = np.asarray(uv_px, np.float64)[keep] - 0.5  # Pillow draws pixel i centred at i
    visible = np.asarray(visibility)[keep] > threshold
    finite = np.isfinite(uv_px).all(-1)
    colors = track_colors(len(keep)).astype(np.float64)
    faded = [tuple(int(c) for c in 0.45 * rgb + 0.55 * 128) for rgb in colors]
    solid = [tuple(int(c) for c in rgb) for rgb in colors]
    for t in range(video.shape[0]):
        image = Image.fromarray(to_uint8(video[t]))
        draw = ImageDraw.Draw(image)
        lo = max(0, t - tail)
        for i in range(len(keep)):
            for s in range(lo, t):  # segment s -> s + 1, styled by its end points' visibility
                if finite[i, s] and finite[i, s + 1]:
                    seen = visible[i, s] and visible[i, s + 1]
                    draw.line([tuple(uv_px[i, s]), tuple(uv_px[i, s + 1])],
                              fill=solid[i] if seen else faded[i], width=2 if seen else 1)
            if finite[i, t]:
                x, y = uv_px[i, t]
                box = [x - radius, y - radius, x + radius, y + radius]
                if visible[i, t]:
                    draw.ellipse(box, fill=solid[i])
                else:
                    draw.ellipse(box, outline=faded[i], width=1)
        yield np.asarray(image)


def plot_trajectory(cam_to_world: np.ndarray, size: int = 512,
                    reference: np.ndarray | None = None) -> np.ndarray:
    """(size,size,3) top-down (x right, z up) plot of camera centres and viewing directions.

    An optional ``reference`` trajectory (T,4,4), e.g. ground truth, is drawn in grey.
    """
    drawn = ([(reference, (150, 150, 150))] if reference is not None else [])
    drawn.append((cam_to_world, (220, 40, 40)))
    centres = np.concatenate([m[:, :3, 3] for m, _ in drawn])[:, [0, 2]]
    lo, hi = centres.min(0), centres.max(0)
    span = max(float((hi - lo).max()), 1e-9)
    margin = 0.12 * size

    def to_px(xz):
        p = (xz - (lo + hi) / 2) / span * (size - 2 * margin) + size / 2
        return [(float(x), float(size - y)) for x, y in p]

    image = Image.new("RGB", (size, size), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    for traj, color in drawn:
        c = traj[:, :3, 3][:, [0, 2]]
        forward = traj[:, :3, 2][:, [0, 2]]
        draw.line(to_px(c), fill=color, width=2)
        norm = np.maximum(np.linalg.norm(forward, axis=1, keepdims=True), 1e-12)
        for a, b in zip(to_px(c), to_px(c + 0.05 * span * forward / norm)):
            draw.line([a, b], fill=(40, 40, 200), width=1)
        a = to_px(c[:1])[0]
        draw.ellipse([a[0] - 4, a[1] - 4, a[0] + 4, a[1] + 4], outline=color, width=2)
    draw.text((8, 8), "camera path, top view (x right, z up); circle = first frame", fill=(0, 0, 0))
    return np.asarray(image)
