"""Focal-length accuracy of predicted pinhole intrinsics."""

from __future__ import annotations

import numpy as np

from d4rt.eval._checks import as_float_array


def focal_metrics(pred_k, gt_k) -> dict[str, float]:
    """Relative focal errors of predicted intrinsics, per axis, median over frames.

    pred_k, gt_k: (T,3,3) pixel intrinsics of the same frames. Returns
    ``fx_rel_error`` = median_t |fx − fx*| / fx*, ``fy_rel_error`` likewise, and the
    median ``fx_fy_ratio`` of the prediction next to the ground truth's
    (``fx_fy_ratio_gt``; 1 for square pixels). Focal lengths are scale-free, so no
    alignment is applied.
    """
    pred = as_float_array(pred_k, "pred_k")
    gt = as_float_array(gt_k, "gt_k")
    if pred.ndim != 3 or pred.shape[1:] != (3, 3) or pred.shape != gt.shape or not len(pred):
        raise ValueError(f"pred_k and gt_k must both be (T,3,3) with T >= 1, got "
                         f"{pred.shape} and {gt.shape}")
    f_pred = pred[:, [0, 1], [0, 1]]
    f_gt = gt[:, [0, 1], [0, 1]]
    if not (f_gt > 0).all():
        raise ValueError("gt_k must have positive focal lengths fx, fy")
    rel = np.abs(f_pred - f_gt) / f_gt
    return {"fx_rel_error": float(np.median(rel[:, 0])), "fy_rel_error": float(np.median(rel[:, 1])),
            "fx_fy_ratio": float(np.median(f_pred[:, 0] / f_pred[:, 1])),
            "fx_fy_ratio_gt": float(np.median(f_gt[:, 0] / f_gt[:, 1]))}
