"""3D point-tracking metrics.

Two protocols:

* **TAPVid-3D** (google-deepmind/tapnet, ``tapnet/tapvid3d/evaluation/metrics.py`` and
  ``evaluate_model.py``), in camera coordinates: APD_3D, Occlusion Accuracy (OA) and the
  3D Average Jaccard (AJ) with depth-adaptive thresholds. :func:`tapvid3d_metrics`.
* **World-frame tracking** (St4RTrack, ``dust3r/track_eval*.py``): APD over fixed metric
  thresholds and the mean end-point error of tracks expressed in one world frame, after a
  global / per-trajectory / Sim(3) alignment. :func:`world_tracking_metrics`.

Arrays are ordered track-major: tracks (N, T, 3), visibility (N, T). Units are those of
the ground truth (metres for the public datasets). All scores are fractions in [0, 1]
(the papers print them ×100).
"""

from __future__ import annotations

import warnings
from collections import defaultdict
from collections.abc import Iterable, Mapping

import numpy as np

from d4rt.eval._checks import as_bool_array, as_float_array, same_shape

PIXEL_THRESHOLDS = (1, 2, 4, 8, 16)
"""TAPVid-3D thresholds, in pixels of the 256-short-side frame."""

FIXED_METRIC_THRESHOLDS = {1: 0.01, 2: 0.04, 4: 0.16, 8: 0.64, 16: 2.56}
"""TAPVid-3D ``use_fixed_metric_threshold`` radii (metres) used instead of the pixel ones."""

TAPVID3D_SCALINGS = (
    "median", "mean", "per_trajectory", "median_on_queries", "reproduce_2d",
    "local_neighborhood", "none",
)

ST4RTRACK_THRESHOLDS = (0.1, 0.3, 0.5, 1.0)
"""St4RTrack world-frame APD radii (metres); a point counts when its distance is <= r."""

WORLD_ALIGNMENTS = ("per_trajectory", "global", "sim3", "none")

_EPS = 1e-12


def intrinsics_at_short_side(fx_fy_cx_cy, height: int, width: int, short_side: int = 256):
    """Rescale ``[fx, fy, cx, cy]`` (pixels of an ``height``×``width`` frame) to a frame whose
    short side is ``short_side`` pixels: every entry times ``short_side / min(H, W)``.

    TAPVid-3D evaluates at 256 px on the short side, so its pixel thresholds are pixels of
    that frame (``evaluate_model.py``).
    """
    k = as_float_array(fx_fy_cx_cy, "fx_fy_cx_cy", shape_tail=(4,), ndim=1)
    if height <= 0 or width <= 0:
        raise ValueError(f"height and width must be positive, got {height}x{width}")
    return k * (short_side / min(height, width))


def _query_frame_values(x: np.ndarray, query_frames: np.ndarray) -> np.ndarray:
    """x: (N, T) -> (N,) value of each track at its query frame."""
    return x[np.arange(x.shape[0]), query_frames]


def _scale_factor(scaling, gt, pred, gt_occ, pred_occ, query_frames):
    """Scale applied to ``pred`` (broadcastable to (N, T, 1)) by a TAPVid-3D scaling mode."""
    if scaling == "none":
        return np.float64(1.0)
    if scaling == "reproduce_2d":
        return gt[..., 2:3] / pred[..., 2:3]
    if scaling in ("per_trajectory", "local_neighborhood"):
        gz = np.maximum(_query_frame_values(gt[..., 2], query_frames), _EPS)
        pz = np.maximum(_query_frame_values(pred[..., 2], query_frames), _EPS)
        return (gz / pz)[:, None, None]
    gt_norm = np.sqrt(np.maximum(_EPS, np.sum(gt**2, axis=-1)))
    pred_norm = np.sqrt(np.maximum(_EPS, np.sum(pred**2, axis=-1)))
    either = gt_occ | pred_occ
    gt_norm = np.where(either, np.nan, gt_norm)
    pred_norm = np.where(either, np.nan, pred_norm)
    if scaling == "median_on_queries":
        gt_norm = _query_frame_values(gt_norm, query_frames)
        pred_norm = _query_frame_values(pred_norm, query_frames)
    reduce = np.nanmean if scaling == "mean" else np.nanmedian
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN -> NaN scale, as the reference
        return reduce(gt_norm) / reduce(pred_norm)


def _local_tracks(gt, pred, gt_occ, pred_occ, radius):
    """``local_neighborhood`` regrouping: for each track i, every (track, frame) sample whose
    ground-truth position lies strictly within ``radius`` of track i's ground truth at the
    same frame becomes one pooled "track" i. Returns (N, L) arrays padded with weight 0 and a
    weight that makes each pooled track count as many visible points as track i itself.
    """
    n = gt.shape[0]
    groups = []
    for i in range(n):
        near = (np.sum((gt - gt[i : i + 1]) ** 2, axis=-1) < radius * radius).reshape(-1)
        groups.append(near)
    length = max(int(g.sum()) for g in groups)

    def gather(x, fill):
        flat = x.reshape(n * x.shape[1], *x.shape[2:])
        out = np.full((n, length, *x.shape[2:]), fill, dtype=x.dtype)
        for i, g in enumerate(groups):
            out[i, : g.sum()] = flat[g]
        return out

    l_gt, l_pred = gather(gt, 0.0), gather(pred, 0.0)
    l_gt_occ, l_pred_occ = gather(gt_occ, False), gather(pred_occ, False)
    valid = gather(np.ones(gt_occ.shape), 0.0)
    own_visible = np.sum(~gt_occ, axis=1, keepdims=True)
    pooled_visible = np.maximum(1.0, np.sum((~l_gt_occ) * valid, axis=1, keepdims=True))
    return l_gt, l_pred, l_gt_occ, l_pred_occ, valid * own_visible / pooled_visible


def tapvid3d_metrics(
    gt_tracks,
    gt_visible,
    pred_tracks,
    pred_visible,
    fx_fy_cx_cy,
    *,
    scaling: str = "median",
    query_frames=None,
    use_fixed_metric_threshold: bool = False,
    local_neighborhood_radius: float = 0.05,
    per_track: bool = False,
) -> dict[str, np.ndarray | float]:
    """TAPVid-3D metrics of one video, camera coordinates.

    Args:
        gt_tracks, pred_tracks: (N, T, 3) points (x, y, z) in each frame's camera (metres for
            the ground truth; the prediction is rescaled by ``scaling``).
        gt_visible, pred_visible: (N, T) bool (threshold probabilities before calling).
        fx_fy_cx_cy: (4,) intrinsics **at the evaluation resolution** — use
            :func:`intrinsics_at_short_side` to get the official 256-px ones.
        scaling: how the prediction is rescaled before scoring (official modes):
            ``median`` one scale ``median|gt| / median|pred|`` of 3D norms over points visible
            in both (NaN when no such point: then no point is within, AJ = APD = 0);
            ``mean`` the same with means; ``median_on_queries`` the same over each track's
            query frame only; ``per_trajectory`` per track, gt depth / predicted depth at its
            query frame (each clamped >= 1e-12); ``reproduce_2d`` per point, gt z / pred z
            (keeps the reprojection, so thresholds become the 2D ones); ``local_neighborhood``
            ``per_trajectory`` scaling, then each track pooled with all samples within
            ``local_neighborhood_radius`` (strict <) at the same frame, counts summed over
            all pools of the video (one value per video, as the reference's unbatched
            ``compute_tapvid3d_metrics``; ``per_track`` gives one per pool); ``none``.
        query_frames: (N,) query frame of each track; needed by ``per_trajectory``,
            ``median_on_queries`` and ``local_neighborhood``. The official
            ``evaluate_model.py`` passes unbatched queries to ``per_trajectory``, which fails
            inside ``np.take_along_axis`` and is reported as all zeros; here the intended
            per-track behaviour is computed.
        use_fixed_metric_threshold: radii 0.01/0.04/0.16/0.64/2.56 m instead of the
            depth-adaptive ``thr_px · z_gt / sqrt(fx·fy)``.
        per_track: return (N,) arrays (counts pooled over frames only).

    Definitions (counts pooled over every track and frame of the video, including the
    query frames; the ground-truth depth sets each point's threshold):
        within_δ  = |P̂ − P|² < (δ · z_gt / sqrt(fx·fy))²          (strict)
        pts_within_δ = #(within_δ ∧ vis_gt) / #vis_gt             (ignores predicted vis)
        jaccard_δ = TP / (#vis_gt + FP), TP = #(within ∧ vis_gt ∧ vis_pred),
                    FP = #(vis_pred ∧ (¬vis_gt ∨ ¬within))
        APD_3D = mean_δ pts_within_δ, AJ = mean_δ jaccard_δ, OA = #(vis_pred == vis_gt) / #all

    NaN predicted coordinates are never "within" (they count as misses); with no visible
    ground truth at all, pts_within and AJ are 0/0 = NaN (as in the reference).

    Returns a dict with ``occlusion_accuracy``, ``pts_within_{δ}``, ``jaccard_{δ}``,
    ``average_pts_within_thresh`` (APD_3D) and ``average_jaccard`` (AJ); floats, or (N,)
    arrays when ``per_track``.
    """
    gt = as_float_array(gt_tracks, "gt_tracks", shape_tail=(3,), ndim=3)
    pred = as_float_array(pred_tracks, "pred_tracks", shape_tail=(3,), ndim=3)
    same_shape(gt, pred, "gt_tracks", "pred_tracks")
    gt_occ = ~as_bool_array(gt_visible, "gt_visible", gt.shape[:2])
    pred_occ = ~as_bool_array(pred_visible, "pred_visible", gt.shape[:2])
    k = as_float_array(fx_fy_cx_cy, "fx_fy_cx_cy", shape_tail=(4,), ndim=1)
    if scaling not in TAPVID3D_SCALINGS:
        raise ValueError(f"scaling must be one of {TAPVID3D_SCALINGS}, got {scaling!r}")
    n, t = gt.shape[:2]
    if n == 0 or t == 0:
        raise ValueError(f"gt_tracks must hold at least one track and frame, got {gt.shape}")
    if scaling in ("per_trajectory", "median_on_queries", "local_neighborhood"):
        if query_frames is None:
            raise ValueError(f"scaling={scaling!r} needs query_frames (N,)")
        qf = np.round(np.asarray(query_frames, dtype=np.float64)).astype(np.int64)
        if qf.shape != (n,) or (qf < 0).any() or (qf >= t).any():
            raise ValueError(f"query_frames must be (N,)={n} frame indices in [0, {t}), got {qf}")
    else:
        qf = None

    scale = _scale_factor(scaling, gt, pred, gt_occ, pred_occ, qf)
    weights = np.ones((n, t))
    if scaling == "local_neighborhood":
        gt, pred, gt_occ, pred_occ, weights = _local_tracks(
            gt, pred, gt_occ, pred_occ, local_neighborhood_radius
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        pred = pred * scale
        axis = 1 if per_track else None
        total = lambda m: np.sum(m * weights, axis=axis)  # noqa: E731
        out: dict[str, np.ndarray | float] = {
            "occlusion_accuracy": total(pred_occ == gt_occ) / total(np.ones_like(gt_occ))
        }
        visible, pred_vis = ~gt_occ, ~pred_occ
        multiplier = gt[..., 2] / np.sqrt(k[0] * k[1])
        sq_dist = np.sum((pred - gt) ** 2, axis=-1)
        fracs, jaccards = [], []
        for thr in PIXEL_THRESHOLDS:
            if use_fixed_metric_threshold:
                radius = FIXED_METRIC_THRESHOLDS[thr]
            else:
                radius = thr * multiplier
            within = sq_dist < np.square(radius)
            correct = within & visible
            frac = total(correct) / total(visible)
            false_pos = pred_vis & (~visible | ~within)
            jac = total(correct & pred_vis) / (total(visible) + total(false_pos))
            out[f"pts_within_{thr}"], out[f"jaccard_{thr}"] = frac, jac
            fracs.append(frac)
            jaccards.append(jac)
        out["average_pts_within_thresh"] = np.mean(fracs, axis=0)
        out["average_jaccard"] = np.mean(jaccards, axis=0)
    if not per_track:
        out = {key: float(v) for key, v in out.items()}
    return out


def average_by_source(per_video: Iterable[tuple[str, Mapping[str, float]]]) -> dict:
    """TAPVid-3D benchmark average: plain mean of per-video metrics within each source
    (adt / pstudio / drivetrack), then plain mean over sources (``evaluate_model.py``).
    A NaN in one video propagates, as ``np.mean`` does in the reference.

    Returns ``{"per_source": {source: {metric: value}}, "overall": {metric: value}}``.
    """
    buckets: dict[str, list[Mapping[str, float]]] = defaultdict(list)
    for source, metrics in per_video:
        buckets[source].append(metrics)
    if not buckets:
        raise ValueError("per_video must contain at least one (source, metrics) pair")

    def mean_of(rows):
        return {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}

    per_source = {src: mean_of(rows) for src, rows in sorted(buckets.items())}
    return {"per_source": per_source, "overall": mean_of(list(per_source.values()))}


def _align_world(gt, pred, alignment):
    """Apply a St4RTrack alignment of pred (N, T, 3) to gt; returns the aligned prediction."""
    if alignment == "none":
        return pred
    if alignment == "global":
        gn = np.maximum(np.linalg.norm(gt, axis=-1), _EPS)
        pn = np.maximum(np.linalg.norm(pred, axis=-1), _EPS)
        return pred * (np.median(gn) / max(np.median(pn), _EPS))
    if alignment == "per_trajectory":
        gn = np.maximum(np.linalg.norm(gt, axis=-1), _EPS)
        pn = np.maximum(np.linalg.norm(pred, axis=-1), _EPS)
        scale = np.median(gn, axis=1) / np.maximum(np.median(pn, axis=1), _EPS)
        return pred * scale[:, None, None]
    from d4rt.eval.pose import umeyama

    s, r, t = umeyama(pred.reshape(-1, 3), gt.reshape(-1, 3), with_scale=True)
    return s * pred @ r.T + t


def world_tracking_metrics(
    gt_world,
    pred_world,
    *,
    alignment: str = "per_trajectory",
    thresholds: tuple[float, ...] = ST4RTRACK_THRESHOLDS,
    valid_tracks=None,
) -> dict[str, float | dict[str, float]]:
    """World-frame 3D tracking metrics following the St4RTrack evaluation.

    Args:
        gt_world, pred_world: (N, T, 3) tracks in one world frame (ground-truth units).
            St4RTrack evaluates the tracks visible in frame 0 over all T frames; pass
            ``valid_tracks`` (N,) bool to select them (e.g. ``gt_visible[:, 0]``).
        alignment: ``per_trajectory`` (St4RTrack's headline: each track scaled by
            median_t |gt| / median_t |pred|), ``global`` (one median-norm ratio over all
            points), ``sim3`` (closed-form Umeyama Sim(3) of all N·T points, St4RTrack's
            ``sim3_closed``; we use the reflection-corrected scale, the reference sums the
            uncorrected singular values — identical unless the best fit is a reflection),
            or ``none``. Norms are clamped >= 1e-12.
        thresholds: radii in ground-truth units; a point is within when dist <= r
            (non-strict, as St4RTrack), counted over ALL points regardless of visibility.

    Returns ``apd`` (mean over thresholds of the fraction within), ``within`` per radius,
    ``epe`` (mean Euclidean distance, St4RTrack's EPE) and ``l1`` (mean over points of the
    L1 norm |dx|+|dy|+|dz|).
    """
    gt = as_float_array(gt_world, "gt_world", shape_tail=(3,), ndim=3)
    pred = as_float_array(pred_world, "pred_world", shape_tail=(3,), ndim=3)
    same_shape(gt, pred, "gt_world", "pred_world")
    if alignment not in WORLD_ALIGNMENTS:
        raise ValueError(f"alignment must be one of {WORLD_ALIGNMENTS}, got {alignment!r}")
    if valid_tracks is not None:
        keep = as_bool_array(valid_tracks, "valid_tracks", gt.shape[:1])
        gt, pred = gt[keep], pred[keep]
    if gt.size == 0:
        raise ValueError("world_tracking_metrics needs at least one (valid) track and frame")
    aligned = _align_world(gt, pred, alignment)
    diff = aligned - gt
    dist = np.linalg.norm(diff, axis=-1)
    within = {str(r): float(np.mean(dist <= r)) for r in thresholds}
    return {
        "apd": float(np.mean(list(within.values()))),
        "within": within,
        "epe": float(np.mean(dist)),
        "l1": float(np.mean(np.sum(np.abs(diff), axis=-1))),
    }
