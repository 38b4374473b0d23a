"""Training queries (paper appendix A): N per clip, a fraction near depth or motion
boundaries, t_src / t_tgt / t_cam uniform with t_tgt = t_cam forced with probability 0.4.

Queries are drawn in view coordinates (d4rt.train.augment.View) and labelled exactly:
synthetic clips answer any query through ``clip.targets``; clips that only carry
trajectories (readers) are queried at their tracks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from d4rt.train.augment import View
from d4rt.train.losses import Supervision
from d4rt.types import Queries


@dataclass(frozen=True)
class QueryConfig:
    num_queries: int = 2048
    boundary_fraction: float = 0.3
    same_target_camera_p: float = 0.4
    boundary_quantile: float = 0.9  # pixels above this Sobel-magnitude quantile are boundaries


def sobel_magnitude(image: torch.Tensor) -> torch.Tensor:
    """(T,H,W) gradient magnitude of (T,H,W) maps with 3×3 Sobel filters, border replicated."""
    kx = torch.tensor([[-1.0, 0, 1], [-2, 0, 2], [-1, 0, 1]])
    k = torch.stack([kx, kx.T])[:, None]
    g = F.conv2d(F.pad(image[:, None].float(), (1, 1, 1, 1), mode="replicate"), k)
    return g.square().sum(1).sqrt()


def boundary_mask(depth: np.ndarray, masks: np.ndarray | None, quantile: float) -> torch.Tensor:
    """(T,H,W) bool: strong Sobel response of log-depth, or an object-id change (motion
    boundary of a moving object), dilated by one pixel."""
    d = torch.from_numpy(np.asarray(depth, np.float32))
    logd = torch.log(d.clamp_min(1e-6)).where(d > 0, 0.0)
    mag = sobel_magnitude(logd)
    edge = mag > torch.quantile(mag.flatten()[:: max(1, mag.numel() // 100_000)], quantile)
    if masks is not None:
        edge |= sobel_magnitude(torch.from_numpy(masks.astype(np.float32))) > 0
    return F.max_pool2d(edge[:, None].float(), 3, 1, 1)[:, 0] > 0


def sample_times(n: int, num_frames: int, same_p: float, gen: torch.Generator, static: bool = True):
    """(t_src, t_tgt, t_cam), each (n,) uniform, with t_cam = t_tgt forced with probability
    ``same_p``; ``static=False`` (labels only at t_tgt = t_src) sets t_tgt = t_src first."""
    t_src = torch.randint(0, num_frames, (n,), generator=gen)
    t_tgt = torch.randint(0, num_frames, (n,), generator=gen)
    t_cam = torch.randint(0, num_frames, (n,), generator=gen)
    same = torch.rand(n, generator=gen) < same_p
    if not static:
        t_tgt = t_src
    return t_src, t_tgt, torch.where(same, t_tgt, t_cam)


def sample_synthetic(clip, view: View, config: QueryConfig, gen: torch.Generator) -> tuple[Queries, Supervision]:
    """Queries in view coordinates and their exact labels from ``clip.targets``."""
    n = config.num_queries
    tv = len(view.frames)
    t_src, t_tgt, t_cam = sample_times(n, tv, config.same_target_camera_p, gen)
    uv = torch.rand(n, 2, generator=gen)
    n_edge = int(round(config.boundary_fraction * n))
    if n_edge:
        uv[:n_edge] = _boundary_uv(clip, view, t_src[:n_edge], config, gen)
    frames = torch.from_numpy(view.frames)
    clip_q = Queries(uv=view.to_clip_uv(uv.double(), t_src).clamp(0, 1),
                     t_src=frames[t_src], t_tgt=frames[t_tgt], t_cam=frames[t_cam])
    gt = clip.targets(clip_q)
    uv_view = view.to_view_uv(gt.uv.double(), t_tgt).float()
    inside = ((uv_view >= 0) & (uv_view <= 1)).all(-1)
    visible = gt.visible & inside
    sup = Supervision(points=gt.points.float(), uv=uv_view, normal=gt.normal.float(), visible=visible,
                      displacement=gt.displacement.float(), has_points=gt.valid, has_uv=gt.valid & visible,
                      has_normal=gt.valid, has_visibility=gt.valid, has_displacement=gt.valid)
    return Queries(uv=uv, t_src=t_src, t_tgt=t_tgt, t_cam=t_cam), sup


def _boundary_uv(clip, view: View, t_src: torch.Tensor, config: QueryConfig, gen) -> torch.Tensor:
    """View-normalised uv on boundary pixels of each query's source frame (uniform where a
    frame's crop holds no boundary pixel)."""
    edges = boundary_mask(clip.depth[view.frames], clip.masks[view.frames] if clip.masks is not None else None,
                          config.boundary_quantile)
    height, width = view.clip_size
    out = torch.rand(len(t_src), 2, generator=gen)
    for t in t_src.unique().tolist():
        rows = (t_src == t).nonzero()[:, 0]
        x0, y0, w, h = view.boxes[t]
        ys, xs = edges[t].nonzero(as_tuple=True)
        u = (xs.double() + 0.5 - x0) / w
        v = (ys.double() + 0.5 - y0) / h
        ok = (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
        if ok.any():
            pick = torch.randint(0, int(ok.sum()), (len(rows),), generator=gen)
            out[rows] = torch.stack([u[ok][pick], v[ok][pick]], -1).float()
    return out


def sample_tracks(clip, view: View, config: QueryConfig, gen: torch.Generator,
                  num_queries: int | None = None) -> tuple[Queries, Supervision]:
    """``num_queries`` (default ``config.num_queries``) queries at ground-truth trajectories
    (clips from readers: tracks_3d world, tracks_2d, visibility, world_to_cam). Query points
    are visible in their source frame and inside the view; normals are not supervised."""
    frames = torch.from_numpy(view.frames)
    tv = len(frames)
    vis = torch.from_numpy(clip.visibility)[:, frames]  # (N, Tv)
    uv2d = torch.from_numpy(clip.tracks_2d).double()[:, frames]
    uv_view = view.to_view_uv(uv2d, torch.arange(tv)[None].expand(len(uv2d), tv)).float()
    inside = ((uv_view >= 0) & (uv_view <= 1)).all(-1)
    ok = (vis & inside).nonzero()
    if len(ok) == 0:
        raise ValueError(f"clip {clip.name!r}: no visible track point inside the view")
    n = config.num_queries if num_queries is None else num_queries
    pick = ok[torch.randint(0, len(ok), (n,), generator=gen)]
    track, t_src = pick[:, 0], pick[:, 1]
    _, t_tgt, t_cam = sample_times(n, tv, config.same_target_camera_p, gen)
    w2c = torch.from_numpy(clip.world_to_cam)[frames]
    x_src = torch.from_numpy(clip.tracks_3d).double()[track, frames[t_src]]
    x_tgt = torch.from_numpy(clip.tracks_3d).double()[track, frames[t_tgt]]
    rot, trans = w2c[t_cam, :3, :3], w2c[t_cam, :3, 3]
    points = (rot @ x_tgt[..., None])[..., 0] + trans
    uv_tgt = uv_view[track, t_tgt]
    visible = vis[track, t_tgt] & inside[track, t_tgt]
    uv_src = uv_view[track, t_src]
    known = torch.isfinite(points).all(-1)  # readers mark untracked positions with NaN
    disp = (rot @ (x_tgt - x_src)[..., None])[..., 0]
    sup = Supervision(points=torch.nan_to_num(points).float(), uv=torch.nan_to_num(uv_tgt), normal=torch.zeros(n, 3),
                      visible=visible, displacement=torch.nan_to_num(disp).float(), has_points=known,
                      has_uv=visible & known, has_normal=torch.zeros(n, dtype=torch.bool),
                      has_visibility=torch.ones(n, dtype=torch.bool),
                      has_displacement=known & torch.isfinite(disp).all(-1))
    return Queries(uv=uv_src.clamp(0, 1), t_src=t_src, t_tgt=t_tgt, t_cam=t_cam), sup
