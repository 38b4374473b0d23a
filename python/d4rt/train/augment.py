"""Training views of a clip: temporal window with stride, per-frame crop boxes resized to a
fixed size, and temporally consistent photometric jitter (paper appendix A).

A :class:`View` maps coordinates both ways, so labels stay exact: a query at normalised
(u, v) of view frame t is the original query at ``to_clip_uv`` in clip frame
``frames[t]``; a target position in clip frame ``frames[t]`` is at ``to_view_uv`` in the
view. Camera frames are unchanged by cropping; intrinsics change (``view_intrinsics``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class AugmentConfig:
    """Probabilities and ranges; defaults follow the paper."""

    crop_scale: tuple[float, float] = (0.3, 1.0)
    crop_aspect: tuple[float, float] = (3 / 4, 4 / 3)
    zoom_in_p: float = 0.05
    max_stride: int = 2
    color_jitter: tuple[float, float, float, float] = (0.3, 0.3, 0.3, 0.05)  # bright, contr, sat, hue
    color_drop_p: float = 0.2
    blur_p: float = 0.4
    blur_sigma: tuple[float, float] = (0.1, 1.5)


@dataclass
class View:
    """frames (Tv,) clip frame indices; boxes (Tv,4) crop (x0, y0, w, h) in clip pixels;
    size (h, w) of the view; clip_size (H, W)."""

    frames: np.ndarray
    boxes: np.ndarray
    size: tuple[int, int]
    clip_size: tuple[int, int]

    def to_clip_uv(self, uv: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """View-normalised uv (...,2) in view frames t (...) -> clip-normalised uv."""
        box = torch.as_tensor(self.boxes, dtype=uv.dtype)[t]
        height, width = self.clip_size
        return torch.stack([(box[..., 0] + uv[..., 0] * box[..., 2]) / width,
                            (box[..., 1] + uv[..., 1] * box[..., 3]) / height], -1)

    def to_view_uv(self, uv: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Clip-normalised uv (...,2) in view frames t (...) -> view-normalised uv."""
        box = torch.as_tensor(self.boxes, dtype=uv.dtype)[t]
        height, width = self.clip_size
        return torch.stack([(uv[..., 0] * width - box[..., 0]) / box[..., 2],
                            (uv[..., 1] * height - box[..., 1]) / box[..., 3]], -1)

    @property
    def aspect_ratio(self) -> float:
        """W/H of what the view shows, in clip pixels: the crop box's aspect (geometric mean
        over frames for a zoom-in), not the view's resized h×w. This is the model's aspect
        input, so that the focal lengths of a resized crop stay recoverable."""
        return float(np.exp(np.mean(np.log(self.boxes[:, 2] / self.boxes[:, 3]))))

    def view_intrinsics(self, intrinsics: np.ndarray) -> np.ndarray:
        """(Tv,3,3) pixel intrinsics of the view from the clip's (T,3,3)."""
        k = np.array(intrinsics[self.frames], dtype=np.float64)
        h, w = self.size
        sx, sy = w / self.boxes[:, 2], h / self.boxes[:, 3]
        k[:, 0, 0] *= sx
        k[:, 1, 1] *= sy
        k[:, 0, 2] = (k[:, 0, 2] - self.boxes[:, 0]) * sx
        k[:, 1, 2] = (k[:, 1, 2] - self.boxes[:, 1]) * sy
        return k

    def render(self, video: np.ndarray) -> torch.Tensor:
        """(Tv,h,w,3) float [0,1] view frames cropped and resized (bilinear, antialiased)."""
        out = []
        height, width = self.clip_size
        for t, (x0, y0, w, h) in zip(self.frames, self.boxes):
            frame = torch.from_numpy(np.array(video[t])).permute(2, 0, 1)[None].float() / 255
            theta = torch.tensor([[[w / width, 0, (2 * x0 + w) / width - 1],
                                   [0, h / height, (2 * y0 + h) / height - 1]]], dtype=torch.float32)
            scale = max(w / self.size[1], h / self.size[0])
            if scale > 1.5:  # anti-alias a strong downscale first
                frame = F.interpolate(frame, scale_factor=1 / scale, mode="area")
            grid = F.affine_grid(theta, [1, 3, *self.size], align_corners=False)
            out.append(F.grid_sample(frame, grid, mode="bilinear", padding_mode="border",
                                     align_corners=False)[0].permute(1, 2, 0))
        return torch.stack(out).clamp(0, 1)


def sample_view(num_frames: int, clip_size: tuple[int, int], view_frames: int, size: tuple[int, int],
                config: AugmentConfig, rng: np.random.Generator, train: bool = True) -> View:
    """Draw a random view (``train``) or the plain one (first frames, full frame)."""
    height, width = clip_size
    if view_frames > num_frames:
        raise ValueError(f"a view of {view_frames} frames needs clips of at least as many, got {num_frames}")
    if not train:
        full = np.tile([0.0, 0.0, width, height], (view_frames, 1))
        return View(np.arange(view_frames), full, size, clip_size)
    strides = [s for s in range(1, config.max_stride + 1) if (view_frames - 1) * s < num_frames]
    stride = int(rng.choice(strides))
    start = int(rng.integers(0, num_frames - (view_frames - 1) * stride))
    frames = start + stride * np.arange(view_frames)
    box = _random_box(clip_size, config, rng)
    if rng.random() < config.zoom_in_p:  # the crop shrinks over time: a zoom-in
        full = np.array([0.0, 0.0, width, height])
        s = np.linspace(0, 1, view_frames)[:, None]
        boxes = (1 - s) * full + s * box
    else:
        boxes = np.tile(box, (view_frames, 1))
    return View(frames, boxes, size, clip_size)


def _random_box(clip_size, config: AugmentConfig, rng) -> np.ndarray:
    height, width = clip_size
    for _ in range(20):
        area = rng.uniform(*config.crop_scale) * height * width
        aspect = math.exp(rng.uniform(math.log(config.crop_aspect[0]), math.log(config.crop_aspect[1])))
        w, h = math.sqrt(area * aspect), math.sqrt(area / aspect)
        if w <= width and h <= height:
            return np.array([rng.uniform(0, width - w), rng.uniform(0, height - h), w, h])
    return np.array([0.0, 0.0, width, height])


def photometric(video: torch.Tensor, config: AugmentConfig, rng: np.random.Generator) -> torch.Tensor:
    """Temporally consistent jitter of (T,h,w,3) [0,1] frames: one draw for the whole clip."""
    b, c, s, hue = config.color_jitter
    x = video * rng.uniform(1 - b, 1 + b)
    mean = x.mean()
    x = (x - mean) * rng.uniform(1 - c, 1 + c) + mean
    gray = (x * torch.tensor([0.299, 0.587, 0.114])).sum(-1, keepdim=True)
    x = (x - gray) * rng.uniform(1 - s, 1 + s) + gray
    x = _rotate_hue(x.clamp(0, 1), rng.uniform(-hue, hue))
    if rng.random() < config.color_drop_p:
        x = (x * torch.tensor([0.299, 0.587, 0.114])).sum(-1, keepdim=True).expand_as(x)
    if rng.random() < config.blur_p:
        x = gaussian_blur(x, rng.uniform(*config.blur_sigma))
    return x.clamp(0, 1)


def _rotate_hue(x: torch.Tensor, turns: float) -> torch.Tensor:
    """Rotate hue by ``turns`` of a full circle (rotation about the grey axis in RGB)."""
    angle = 2 * math.pi * turns
    cos, sin = math.cos(angle), math.sin(angle)
    k = 1 / 3
    sq = math.sqrt(k)
    m = torch.tensor([
        [cos + (1 - cos) * k, k * (1 - cos) - sq * sin, k * (1 - cos) + sq * sin],
        [k * (1 - cos) + sq * sin, cos + k * (1 - cos), k * (1 - cos) - sq * sin],
        [k * (1 - cos) - sq * sin, k * (1 - cos) + sq * sin, cos + k * (1 - cos)],
    ], dtype=x.dtype)
    return x @ m.T


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of (T,h,w,3) frames, border replicated."""
    radius = max(1, int(math.ceil(3 * sigma)))
    k = torch.exp(-0.5 * (torch.arange(-radius, radius + 1, dtype=x.dtype) / sigma) ** 2)
    k = k / k.sum()
    y = x.permute(0, 3, 1, 2).reshape(-1, 1, *x.shape[1:3])
    y = F.conv2d(F.pad(y, (radius, radius, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    y = F.conv2d(F.pad(y, (0, 0, radius, radius), mode="replicate"), k.view(1, 1, -1, 1))
    return y.reshape(x.shape[0], 3, *x.shape[1:3]).permute(0, 2, 3, 1)
