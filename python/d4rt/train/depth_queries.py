"""Training queries labelled from depth maps + intrinsics + poses (clips without tracks).

A query sits at a pixel centre of its source frame, so its 3D label is exact: the depth
there, unprojected with the frame's K and moved into camera t_cam with the poses. Depth
says nothing about motion, so t_tgt = t_src, except in clips marked static
(``clip.meta["static"]``), where any t_tgt is the same world point; there the 2D target is
its projection into frame t_tgt and visibility a depth test against that frame's depth map.
Displacements are zero (the point does not move between t_src and t_tgt). Normals come
from ``clip.normals`` or, where none are given, from the depth map's central differences
(masked near depth discontinuities and invalid pixels).
"""

from __future__ import annotations

import numpy as np
import torch

from d4rt.train.augment import View
from d4rt.train.losses import Supervision
from d4rt.train.sampling import QueryConfig, boundary_mask, sample_times
from d4rt.types import Queries

OCCLUSION_RTOL = 0.03  # |z - depth| / depth below this: visible; above 2x this: occluded
NORMAL_RTOL = 0.05  # neighbours differing more in depth than this make a normal unreliable


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Bool mask of usable depth values (finite and > 0)."""
    return np.isfinite(depth) & (depth > 0)


def _pick_pixels(masks: torch.Tensor, view: View, t: torch.Tensor, gen) -> tuple[torch.Tensor, torch.Tensor]:
    """Integer clip pixels (x, y), one per entry of ``t`` (view frames), drawn uniformly
    among the True pixels of ``masks[t]`` whose centres lie inside that frame's crop
    (uniformly in the crop where there are none)."""
    height, width = view.clip_size
    x = torch.zeros(len(t), dtype=torch.long)
    y = torch.zeros(len(t), dtype=torch.long)
    for f in t.unique().tolist():
        rows = (t == f).nonzero()[:, 0]
        x0, y0, w, h = view.boxes[f]
        xa, xb = max(0, int(np.ceil(x0 - 0.5))), min(width - 1, int(np.floor(x0 + w - 0.5)))
        ya, yb = max(0, int(np.ceil(y0 - 0.5))), min(height - 1, int(np.floor(y0 + h - 0.5)))
        ys, xs = masks[f, ya:yb + 1, xa:xb + 1].nonzero(as_tuple=True)
        if len(xs):
            pick = torch.randint(0, len(xs), (len(rows),), generator=gen)
            x[rows], y[rows] = xs[pick] + xa, ys[pick] + ya
        else:
            x[rows] = torch.randint(xa, xb + 1, (len(rows),), generator=gen)
            y[rows] = torch.randint(ya, yb + 1, (len(rows),), generator=gen)
    return x, y


def unproject(depth: torch.Tensor, x: torch.Tensor, y: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """(...,3) camera points at pixel centres (x+0.5, y+0.5) with depth (...) and K (...,3,3)."""
    px = (x.double() + 0.5 - k[..., 0, 2]) / k[..., 0, 0]
    py = (y.double() + 0.5 - k[..., 1, 2]) / k[..., 1, 1]
    return torch.stack([px, py, torch.ones_like(px)], -1) * depth.double()[..., None]


def depth_normals(depth: torch.Tensor, f: torch.Tensor, x: torch.Tensor, y: torch.Tensor,
                  k: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals (M,3) toward the camera at pixels (x, y) of frames f of ``depth`` (T,H,W)
    from central differences of the unprojected neighbours, and where they are reliable (M,)."""
    _, height, width = depth.shape
    xs = torch.stack([x - 1, x + 1, x, x]).clamp(0, width - 1)
    ys = torch.stack([y, y, y - 1, y + 1]).clamp(0, height - 1)
    d = depth[f[None].expand(4, -1), ys, xs].double()
    centre = depth[f, y, x].double()
    p = unproject(d, xs, ys, k[None].expand(4, -1, -1, -1))
    n = torch.linalg.cross(p[1] - p[0], p[3] - p[2], dim=-1)
    norm = n.norm(dim=-1, keepdim=True)
    n = n / norm.clamp_min(1e-12)
    centre_p = unproject(centre, x, y, k)
    n = torch.where((n * centre_p).sum(-1, keepdim=True) > 0, -n, n)
    inside = (x >= 1) & (x <= width - 2) & (y >= 1) & (y <= height - 2)
    smooth = ((d - centre).abs() < NORMAL_RTOL * centre).all(0) & (d > 0).all(0) & torch.isfinite(d).all(0)
    return n, inside & smooth & (norm[..., 0] > 0)


def sample_depth(clip, view: View, config: QueryConfig, gen: torch.Generator,
                 num_queries: int | None = None) -> tuple[Queries, Supervision]:
    """``num_queries`` (default ``config.num_queries``) queries at valid-depth pixel centres
    of the view, a ``boundary_fraction`` of them on depth (and object-mask) boundaries, and
    their labels from ``clip.depth``, ``clip.intrinsics``, ``clip.world_to_cam``."""
    n = config.num_queries if num_queries is None else num_queries
    frames = torch.from_numpy(view.frames)
    static = bool(clip.meta.get("static", False))
    t_src, t_tgt, t_cam = sample_times(n, len(frames), config.same_target_camera_p, gen, static=static)
    depth_np = np.asarray(clip.depth[view.frames], dtype=np.float32)
    valid = torch.from_numpy(valid_depth(depth_np))
    depth = torch.from_numpy(np.where(valid.numpy(), depth_np, 0.0).astype(np.float32))
    n_edge = int(round(config.boundary_fraction * n))
    x = torch.zeros(n, dtype=torch.long)
    y = torch.zeros(n, dtype=torch.long)
    if n_edge:
        masks = clip.masks[view.frames] if clip.masks is not None else None
        edges = boundary_mask(depth.numpy(), masks, config.boundary_quantile) & valid
        x[:n_edge], y[:n_edge] = _pick_pixels(edges, view, t_src[:n_edge], gen)
    x[n_edge:], y[n_edge:] = _pick_pixels(valid, view, t_src[n_edge:], gen)
    height, width = view.clip_size
    clip_uv = torch.stack([(x.double() + 0.5) / width, (y.double() + 0.5) / height], -1)
    uv_query = view.to_view_uv(clip_uv, t_src).float()

    k = torch.from_numpy(np.asarray(clip.intrinsics[view.frames], dtype=np.float64))
    w2c = torch.from_numpy(np.asarray(clip.world_to_cam[view.frames], dtype=np.float64))
    c2w = torch.linalg.inv(w2c)
    d_src = depth[t_src, y, x]
    has_points = d_src > 0
    p_src = unproject(d_src, x, y, k[t_src])
    world = (c2w[t_src, :3, :3] @ p_src[..., None])[..., 0] + c2w[t_src, :3, 3]
    rot_cam = w2c[t_cam, :3, :3]
    points = (rot_cam @ world[..., None])[..., 0] + w2c[t_cam, :3, 3]

    # the 2D target and visibility in frame t_tgt (t_tgt = t_src unless the clip is static)
    p_tgt = (w2c[t_tgt, :3, :3] @ world[..., None])[..., 0] + w2c[t_tgt, :3, 3]
    z = p_tgt[:, 2]
    k_tgt = k[t_tgt]
    front = z > 1e-9
    zs = torch.where(front, z, 1.0)
    px = k_tgt[:, 0, 0] * p_tgt[:, 0] / zs + k_tgt[:, 0, 2]
    py = k_tgt[:, 1, 1] * p_tgt[:, 1] / zs + k_tgt[:, 1, 2]
    on_image = front & (px >= 0) & (px < width) & (py >= 0) & (py < height)
    xi = px.floor().long().clamp(0, width - 1)
    yi = py.floor().long().clamp(0, height - 1)
    d_tgt = depth[t_tgt, yi, xi].double()
    seen = on_image & (d_tgt > 0) & ((z - d_tgt).abs() <= OCCLUSION_RTOL * d_tgt)
    hidden = on_image & (d_tgt > 0) & (z - d_tgt > 2 * OCCLUSION_RTOL * d_tgt)
    same = t_tgt == t_src
    uv_tgt = view.to_view_uv(torch.stack([px / width, py / height], -1), t_tgt).float()
    uv_tgt = torch.where(same[:, None], uv_query, uv_tgt)
    seen = torch.where(same, torch.ones_like(seen), seen)
    decided = same | seen | hidden | ~on_image
    inside = ((uv_tgt >= 0) & (uv_tgt <= 1)).all(-1)
    visible = seen & inside

    if clip.normals is not None:
        normals = torch.from_numpy(np.asarray(clip.normals[view.frames], dtype=np.float32))
        n_src = normals[t_src, y, x].double()
        has_normal = n_src.norm(dim=-1) > 0.5
    else:
        n_src, has_normal = depth_normals(depth, t_src, x, y, k[t_src])
    n_world = (c2w[t_src, :3, :3] @ n_src[..., None])[..., 0]
    normal = (rot_cam @ n_world[..., None])[..., 0]

    sup = Supervision(points=points.float(), uv=torch.nan_to_num(uv_tgt), normal=normal.float(),
                      visible=visible, displacement=torch.zeros(n, 3),
                      has_points=has_points, has_uv=has_points & visible,
                      has_normal=has_points & has_normal, has_visibility=has_points & decided,
                      has_displacement=has_points)
    return Queries(uv=uv_query, t_src=t_src, t_tgt=t_tgt, t_cam=t_cam), sup
