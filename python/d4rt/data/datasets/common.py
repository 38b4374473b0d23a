"""Shared pieces of the dataset readers: frame selection, file formats (PFM, EXR, COLMAP
text), pose conversions and resizing a frame with its intrinsics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from d4rt.data.readers import check_frame_selection
from d4rt.extras import require as require_extra


class NoFrames(ValueError):
    """A frame range that selects no frame of a sequence."""


def select_frames(n: int, start: int = 0, stop: int | None = None, stride: int = 1) -> list[int]:
    """Indices start, start+stride, ... below ``stop`` (default n) of a sequence of n frames."""
    check_frame_selection(stride, None)
    stop = n if stop is None else stop
    if not (isinstance(start, int) and isinstance(stop, int)) or not 0 <= start < min(stop, n):
        raise NoFrames(f"frame range start={start!r}, stop={stop!r} selects nothing of {n} frames")
    return list(range(start, min(stop, n), stride))


def require(path: Path, what: str) -> Path:
    """``path`` if it exists, else a ValueError naming the missing file and what it is."""
    if not path.exists():
        raise ValueError(f"missing {what}: {str(path)!r}")
    return path


def mask_depth(depth: np.ndarray, max_depth: float | None = None) -> np.ndarray:
    """float32 depth with non-finite, <= 0 and (when given) >= max_depth values set to 0."""
    depth = np.asarray(depth, dtype=np.float32).copy()
    bad = ~np.isfinite(depth) | (depth <= 0)
    if max_depth is not None:
        bad |= depth >= max_depth
    depth[bad] = 0.0
    return depth


def stack_frames(frames: list[np.ndarray], depth: list[np.ndarray], where: str) -> tuple[np.ndarray, np.ndarray]:
    """Stacked video (T,H,W,3) and depth (T,H,W); a ValueError when their sizes differ."""
    for i, (f, d) in enumerate(zip(frames, depth)):
        if f.shape[:2] != d.shape:
            raise ValueError(f"{where}: frame {i} is {f.shape[1]}x{f.shape[0]} but its depth map is "
                             f"{d.shape[1]}x{d.shape[0]} (W x H)")
    return np.stack(frames), np.stack(depth)


def resize_frame(image: np.ndarray, k: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Resize (H,W,3) uint8 to ``size`` = (h, w) (bicubic, antialiased) and scale K (pixel
    edges map to pixel edges: x' = x · w / W)."""
    h, w = size
    H, W = image.shape[:2]
    out = np.asarray(Image.fromarray(image).resize((w, h), Image.BICUBIC))
    k = np.array(k, dtype=np.float64)
    k[0] *= w / W
    k[1] *= h / H
    k[2] = [0.0, 0.0, 1.0]
    return out, k


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation of unit quaternions (..., 4) ordered (x, y, z, w)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) from rotations (..., 3, 3) and translations (..., 3)."""
    m = np.zeros((*R.shape[:-2], 4, 4))
    m[..., :3, :3] = R
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


# ---------------------------------------------------------------------------- PFM
def read_pfm(path: str | Path) -> np.ndarray:
    """(H, W) or (H, W, 3) float32 of a PFM file ('Pf' grey / 'PF' colour; negative scale =
    little-endian; rows stored bottom to top)."""
    with open(path, "rb") as f:
        kind = f.readline().strip()
        if kind not in (b"Pf", b"PF"):
            raise ValueError(f"{str(path)!r} is not a PFM file (header {kind!r})")
        w, h = (int(v) for v in f.readline().split())
        scale = float(f.readline().strip())
        channels = 1 if kind == b"Pf" else 3
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4")
    if data.size != w * h * channels:
        raise ValueError(f"{str(path)!r}: {data.size} values for a {w}x{h}x{channels} PFM")
    shape = (h, w) if channels == 1 else (h, w, 3)
    return np.ascontiguousarray(data.reshape(shape)[::-1]).astype(np.float32)


def write_pfm(path: str | Path, image: np.ndarray) -> None:
    """Write a little-endian PFM (grey for (H, W), colour for (H, W, 3))."""
    image = np.asarray(image, dtype="<f4")
    kind = b"Pf" if image.ndim == 2 else b"PF"
    with open(path, "wb") as f:
        f.write(kind + b"\n" + f"{image.shape[1]} {image.shape[0]}\n-1\n".encode())
        f.write(np.ascontiguousarray(image[::-1]).tobytes())


# ---------------------------------------------------------------------------- EXR
def read_exr(path: str | Path) -> np.ndarray:
    """(H, W) float32 of the first channel of an OpenEXR file (the ``data`` extra)."""
    OpenEXR = require_extra("OpenEXR", "data", "reading .exr depth")
    with OpenEXR.File(str(path)) as f:
        channels = f.channels()
        name = next((c for c in ("Y", "Z", "R", "depth") if c in channels), next(iter(channels)))
        return np.asarray(channels[name].pixels, dtype=np.float32)


def write_exr(path: str | Path, depth: np.ndarray, channel: str = "Y") -> None:
    """Write (H, W) float32 as a one-channel OpenEXR file."""
    OpenEXR = require_extra("OpenEXR", "data", "writing .exr depth")

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {channel: np.ascontiguousarray(depth, dtype=np.float32)}) as f:
        f.write(str(path))


# ---------------------------------------------------------------------------- COLMAP text
def read_colmap_cameras(path: Path) -> dict[int, tuple[np.ndarray, tuple[int, int]]]:
    """COLMAP cameras.txt -> {camera_id: (K (3,3), (W, H))}; pinhole models only
    (SIMPLE_PINHOLE, PINHOLE; OPENCV / RADIAL ... with all-zero distortion)."""
    cams = {}
    for line in require(path, "COLMAP cameras.txt").read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        cid, model, w, h = int(parts[0]), parts[1], int(parts[2]), int(parts[3])
        p = np.array(parts[4:], dtype=np.float64)
        if model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") and (model == "SIMPLE_PINHOLE" or not p[3:].any()):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        elif model in ("PINHOLE", "OPENCV", "FULL_OPENCV", "OPENCV_FISHEYE") and (
                model == "PINHOLE" or not p[4:].any()):
            fx, fy, cx, cy = p[:4]
        else:
            raise ValueError(f"{str(path)!r}: camera {cid} is {model} with distortion {p.tolist()}; "
                             "undistort the images first (the dataset's undistortion script)")
        cams[cid] = (np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), (w, h))
    return cams


def read_colmap_images(path: Path) -> list[tuple[str, int, np.ndarray]]:
    """COLMAP images.txt -> [(name, camera_id, world_to_cam (4,4))] sorted by name. Each
    image is two lines: ``ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` then its 2D points."""
    lines = [line for line in require(path, "COLMAP images.txt").read_text().splitlines()
             if not line.startswith("#")]
    out = []
    for line in lines[0::2]:
        parts = line.split()
        if len(parts) < 10:
            continue
        qw, qx, qy, qz, tx, ty, tz = (float(v) for v in parts[1:8])
        w2c = rigid(quaternion_matrix(np.array([qx, qy, qz, qw])), np.array([tx, ty, tz]))
        out.append((" ".join(parts[9:]), int(parts[8]), w2c))
    return sorted(out, key=lambda e: e[0])
