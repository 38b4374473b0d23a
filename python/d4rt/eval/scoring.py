"""Every metric of one clip whose ground truth is present, from a method's `Answers`
(`evaluate_clip`), and the conversions it needs (resizing maps, unprojecting depth).

Clips follow ``d4rt.data.Clip`` (video, depth, intrinsics, world_to_cam, tracks_3d in the
world frame, visibility, track_queries, name, source, meta); only the attributes a metric
needs are read, and a metric whose ground truth is absent (None) is skipped.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from d4rt.eval import depth as depth_metrics
from d4rt.eval import pose as pose_metrics
from d4rt.eval.answers import Answers
from d4rt.eval.benchmarks import BenchmarkSpec
from d4rt.eval.boundary import pdbe, true_edges
from d4rt.eval.intrinsics import focal_metrics
from d4rt.eval.pointcloud import pointcloud_l1
from d4rt.eval.tracking3d import intrinsics_at_short_side, tapvid3d_metrics, world_tracking_metrics

VISIBILITY_THRESHOLD = 0.5
"""A predicted track point is visible when its visibility probability is > 0.5."""


def resize_bilinear(maps: np.ndarray, height: int, width: int) -> np.ndarray:
    """(T, h, w) -> (T, height, width), bilinear with pixel centres aligned
    (``align_corners=False``), for predictions at another resolution than the gt."""
    t, h, w = maps.shape
    if (h, w) == (height, width):
        return maps
    ys = np.clip((np.arange(height) + 0.5) * h / height - 0.5, 0, h - 1)
    xs = np.clip((np.arange(width) + 0.5) * w / width - 0.5, 0, w - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    wy, wx = (ys - y0)[None, :, None], (xs - x0)[None, None, :]
    top = maps[:, y0][:, :, x0] * (1 - wx) + maps[:, y0][:, :, x1] * wx
    bottom = maps[:, y1][:, :, x0] * (1 - wx) + maps[:, y1][:, :, x1] * wx
    return top * (1 - wy) + bottom * wy


def unproject(depth: np.ndarray, intrinsics: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """Depth (T,H,W) with K (T,3,3) px and cam_to_world (T,4,4) -> world points (T,H,W,3);
    pixel (x, y) is the ray through its centre (x + 0.5, y + 0.5)."""
    t, h, w = depth.shape
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    pix = np.stack([xs, ys, np.ones_like(xs)], -1)  # (H, W, 3)
    rays = np.einsum("tij,hwj->thwi", np.linalg.inv(intrinsics), pix)
    cam = rays * depth[..., None]
    return np.einsum("tij,thwj->thwi", cam_to_world[:, :3, :3], cam) + cam_to_world[:, None,
                                                                                     None, :3, 3]


def first_camera_points(depth: np.ndarray, intrinsics: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
    """Depth (T,H,W) with K (T,3,3) px and world_to_cam (T,4,4) of any world -> points
    (T,H,W,3) in camera 0's frame, where a method's world points are (``Answers.points``)."""
    w2c = np.asarray(world_to_cam, dtype=np.float64)
    return unproject(depth, intrinsics, w2c[0] @ np.linalg.inv(w2c))


def first_camera_tracks(tracks_world: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
    """(N,T,3) tracks in any world, with world_to_cam (T,4,4) -> camera 0's frame, where a
    method's world tracks are (``Tracks.points_world``)."""
    w2c0 = np.asarray(world_to_cam, dtype=np.float64)[0]
    return np.asarray(tracks_world, dtype=np.float64) @ w2c0[:3, :3].T + w2c0[:3, 3]


def depth_limits(preset: str | None) -> depth_metrics.DepthPreset:
    """The valid range (and post clip) of depth preset ``preset``; None: d > 0, no clip."""
    return depth_metrics.PRESETS[preset] if preset else depth_metrics.DepthPreset(max_depth=None)


def fx_fy_cx_cy(clip) -> np.ndarray | None:
    """(fx, fy, cx, cy) px of a clip's first frame (TAPVid-3D keeps them in meta), or None."""
    meta = getattr(clip, "meta", None) or {}
    if "fx_fy_cx_cy" in meta:
        return np.asarray(meta["fx_fy_cx_cy"], dtype=np.float64)
    if getattr(clip, "intrinsics", None) is not None:
        k = np.asarray(clip.intrinsics[0], dtype=np.float64)
        return np.array([k[0, 0], k[1, 1], k[0, 2], k[1, 2]])
    return None


def given_intrinsics(clip) -> np.ndarray | None:
    """What a method is told of a clip's cameras on a benchmark with known intrinsics: its
    per-frame K (T,3,3) px, else TAPVid-3D's (fx, fy, cx, cy), else None."""
    if getattr(clip, "intrinsics", None) is not None:
        return np.asarray(clip.intrinsics, dtype=np.float64)
    return fx_fy_cx_cy(clip)


def camera_tracks(clip) -> np.ndarray:
    """(N, T, 3) ground-truth tracks of a clip in each frame's camera."""
    if hasattr(clip, "tracks_in_camera"):
        return np.asarray(clip.tracks_in_camera(), dtype=np.float64)
    tracks = np.asarray(clip.tracks_3d, dtype=np.float64)  # world -> camera t
    w2c = np.asarray(clip.world_to_cam, dtype=np.float64)
    return np.einsum("tij,ntj->nti", w2c[:, :3, :3], tracks) + w2c[None, :, :3, 3]


def has_truth(clip, *names) -> bool:
    """Whether the clip holds every named ground truth (attribute not None)."""
    return all(getattr(clip, n, None) is not None for n in names)


def boundary_errors(pred: np.ndarray, gt: np.ndarray, fits: dict[str, dict[str, Any]],
                    preset: str | None) -> dict[str, dict[str, Any]]:
    """PDBE of a sequence's prediction (T,H,W) float32 at the gt's resolution under each
    alignment of ``fits`` (alignment -> its AbsRel's ``scale`` and ``shift``): the prediction
    aligned as its AbsRel was, then the preset's clip, scored on the pixels AbsRel scores
    (the gt valid inside the preset's range); the gt's edges are found once."""
    limits = depth_limits(preset)
    valid = depth_metrics.valid_mask(gt, limits.max_depth)
    edges = true_edges(gt, valid)
    as_p = pred.dtype.type
    out = {}
    for alignment, fit in fits.items():
        aligned = as_p(fit["scale"]) * pred + as_p(fit["shift"])
        if limits.post_clip_max is not None:
            aligned = np.minimum(aligned, as_p(limits.post_clip_max))
        out[alignment] = pdbe(aligned, gt, valid, gt_edges=edges)
    return out


def evaluate_clip(clip, rec: Answers, spec: BenchmarkSpec) -> dict[str, Any]:
    """All metrics of one clip whose ground truth is present, from a method's answers
    ``rec``, and ``maps``: how they were decoded (``rec.maps``, where given). Returns a
    JSON-ready dict."""
    video = np.asarray(clip.video)
    t, h, w = video.shape[:3]
    out: dict[str, Any] = {"name": getattr(clip, "name", ""),
                           "source": getattr(clip, "source", "") or spec.name, "num_frames": t,
                           **({} if rec.maps is None else {"maps": dict(rec.maps)})}
    # clips without real extrinsics (TAPVid-3D) mark meta["world"] == "camera"
    has_world = has_truth(clip, "world_to_cam") and (
        (getattr(clip, "meta", None) or {}).get("world") != "camera")
    if spec.eval_depth and has_truth(clip, "depth"):
        # dtypes as the reference sees them: gt as the dataset stores it, float32 predictions
        gt = np.asarray(clip.depth)
        if spec.gt_depth_scale is not None:  # the png's integers, read in float64
            gt = np.round(gt.astype(np.float64) * spec.gt_depth_scale) / spec.gt_depth_scale
        pred = resize_bilinear(np.asarray(rec.depth, dtype=np.float64), *gt.shape[1:])
        pred = pred.astype(np.float32)
        out["depth"] = {a: depth_metrics.video_depth_metrics(pred, gt, alignment=a,
                                                             preset=spec.depth_preset)
                        for a in spec.depth_alignments}
        if spec.eval_boundaries:
            out["depth_boundaries"] = boundary_errors(pred, gt, out["depth"], spec.depth_preset)
    if spec.eval_intrinsics and has_truth(clip, "intrinsics"):
        out["intrinsics"] = focal_metrics(rec.intrinsics, clip.intrinsics)
    if spec.eval_pose and has_world:
        gt_w2c = np.asarray(clip.world_to_cam, dtype=np.float64)
        pred_c2w = np.asarray(rec.cam_to_world, dtype=np.float64)
        gt_c2w = np.linalg.inv(gt_w2c)
        out["pose"] = pose_metrics.trajectory_metrics(pred_c2w, gt_c2w)
    if spec.eval_pose and spec.eval_pose_pairs and has_world:  # every frame pair, for AUC
        native = {"vggt": (np.linalg.inv(pred_c2w), gt_w2c, "world_to_cam"),
                  "mapanything": (pred_c2w, gt_c2w, "cam_to_world")}
        out["pose_pairs"] = {}
        for protocol, (pred, gt, convention) in native.items():
            r_err, t_err = pose_metrics.relative_pose_errors(pred, gt, protocol=protocol,
                                                             convention=convention)
            out["pose_pairs"][protocol] = {"rot_deg": r_err.tolist(), "trans_deg": t_err.tolist()}
    if has_truth(clip, "tracks_3d", "visibility", "track_queries") and (
        spec.eval_tracks or spec.eval_world_tracks
    ):
        queries = np.asarray(clip.track_queries, dtype=np.float64)
        tracks = rec.track(queries)
        gt_vis = np.asarray(clip.visibility, dtype=bool)
        if spec.eval_tracks and (k := fx_fy_cx_cy(clip)) is not None:
            k256 = intrinsics_at_short_side(k, h, w)
            pred_vis = np.asarray(tracks.visibility) > VISIBILITY_THRESHOLD
            out["tracks"] = {
                s: tapvid3d_metrics(camera_tracks(clip), gt_vis, tracks.points_cam, pred_vis,
                                    k256, scaling=s, query_frames=queries[:, 0])
                for s in spec.tracking_scalings
            }
        if spec.eval_world_tracks and has_world and gt_vis[:, 0].any():
            # St4RTrack: the tracks visible in frame 0, over all frames; the gt in camera 0's frame
            out["world_tracks"] = world_tracking_metrics(
                first_camera_tracks(clip.tracks_3d, clip.world_to_cam), tracks.points_world,
                alignment="per_trajectory", valid_tracks=gt_vis[:, 0],
            )
    if spec.eval_pointcloud and has_world and has_truth(clip, "depth", "intrinsics"):
        # the gt in camera 0's frame, as the prediction; the depth preset's range (Sintel < 70 m)
        gt_depth = np.asarray(clip.depth, dtype=np.float64)
        gt_pts = first_camera_points(gt_depth, np.asarray(clip.intrinsics, dtype=np.float64), clip.world_to_cam)
        pred_pts = np.asarray(rec.points, dtype=np.float64)
        if pred_pts.shape == gt_pts.shape:
            valid = depth_metrics.valid_mask(gt_depth, depth_limits(spec.depth_preset).max_depth)
            out["pointcloud"] = pointcloud_l1(pred_pts, gt_pts, valid)
    return out
