"""The D4RT training objective (paper §2.3, appendix A).

L = λ_3D·L_3D + λ_2D·L_2D + λ_normal·L_normal + λ_vis·L_vis + λ_disp·L_disp, with
L_3D = c·|n(P̂) − n(P)|₁ − λ_conf·log c, where n() divides a sample's points by their own
mean depth (mean |z| over the supervised queries) and applies sign(x)·log(1 + |x|).
Each term is averaged over the queries of a sample where its label exists, then over the
samples that have any such label (so per-rank losses average exactly to the global one
when every sample carries every label).

Confidence: the model outputs c = 1 + softplus(x) ≥ 1 (d4rt.model). With a plain sigmoid
c ∈ (0, 1), c·L − λ log c is minimised by c = λ/L, which drives c → 0 on the large
early errors and scales the 3D gradient away; with c ≥ 1 the 3D term keeps at least its
full gradient and confidence only grows where the error is already below λ_conf.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F

from d4rt.types import Prediction


@dataclass(frozen=True)
class LossWeights:
    """Term weights; defaults are the paper's."""

    points: float = 1.0
    uv: float = 0.1
    visibility: float = 0.1
    displacement: float = 0.1
    confidence: float = 0.2
    normal: float = 0.5


@dataclass
class Supervision:
    """Labels of (B, M) queries and masks of where each label exists.

    points (B,M,3) in camera t_cam; uv (B,M,2) normalised at t_tgt; normal (B,M,3) unit;
    visible (B,M) bool; displacement (B,M,3) in t_cam axes. has_* (B,M) bool.
    """

    points: torch.Tensor
    uv: torch.Tensor
    normal: torch.Tensor
    visible: torch.Tensor
    displacement: torch.Tensor
    has_points: torch.Tensor
    has_uv: torch.Tensor
    has_normal: torch.Tensor
    has_visibility: torch.Tensor
    has_displacement: torch.Tensor

    @staticmethod
    def stack(items: list[Supervision]) -> Supervision:
        return Supervision(**{f.name: torch.stack([getattr(s, f.name) for s in items])
                              for f in fields(Supervision)})

    @staticmethod
    def cat(items: list[Supervision]) -> Supervision:
        """Concatenate the labels of one sample's query sets, each (M_i, ...)."""
        return Supervision(**{f.name: torch.cat([getattr(s, f.name) for s in items])
                              for f in fields(Supervision)})

    def to(self, device, non_blocking: bool = False) -> Supervision:
        return Supervision(**{f.name: getattr(self, f.name).to(device, non_blocking=non_blocking)
                              for f in fields(Supervision)})

    def pin_memory(self) -> Supervision:
        return Supervision(**{f.name: getattr(self, f.name).pin_memory() for f in fields(Supervision)})


def log_normalise(points: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """sign(x)·log(1+|x|) of points (B,M,3) divided by their mean |z| over mask (B,M).

    Returns the transformed points and the (B,) scales.
    """
    m = mask.to(points.dtype)
    scale = (points[..., 2].abs() * m).sum(-1) / m.sum(-1).clamp_min(1)
    scaled = points / scale.clamp_min(1e-6)[:, None, None]
    return torch.sign(scaled) * torch.log1p(scaled.abs()), scale


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of (B,M) values over mask per sample, then over samples with any mask."""
    m = mask.to(values.dtype)
    count = m.sum(-1)
    per_sample = (values * m).sum(-1) / count.clamp_min(1)
    has = count > 0
    if not has.any():
        return values.sum() * 0.0  # keeps the graph; no label of this kind in the batch
    return per_sample[has].mean()


def d4rt_loss(pred: Prediction, sup: Supervision, weights: LossWeights = LossWeights()):
    """Total loss (scalar) and a dict of its unweighted terms (detached floats), plus
    ``points_l1``, the 3D error without the confidence weight (for monitoring)."""
    pred_n, pred_scale = log_normalise(pred.points.float(), sup.has_points)
    gt_n, gt_scale = log_normalise(sup.points.float(), sup.has_points)
    err3d = (pred_n - gt_n).abs().sum(-1)
    conf = pred.confidence.float()
    l3d = masked_mean(conf * err3d, sup.has_points)
    lconf = masked_mean(-torch.log(conf), sup.has_points)
    l2d = masked_mean((pred.uv.float() - sup.uv.float()).abs().sum(-1), sup.has_uv)
    cos = F.cosine_similarity(pred.normal.float(), sup.normal.float(), dim=-1, eps=1e-6)
    lnormal = masked_mean(1 - cos, sup.has_normal)
    lvis = masked_mean(F.binary_cross_entropy_with_logits(
        pred.visibility_logit.float(), sup.visible.float(), reduction="none"), sup.has_visibility)
    disp_p = pred.displacement.float() / pred_scale.clamp_min(1e-6)[:, None, None]
    disp_g = sup.displacement.float() / gt_scale.clamp_min(1e-6)[:, None, None]
    ldisp = masked_mean((disp_p - disp_g).abs().sum(-1), sup.has_displacement)
    total = (weights.points * l3d + weights.confidence * lconf + weights.uv * l2d
             + weights.normal * lnormal + weights.visibility * lvis + weights.displacement * ldisp)
    terms = {"points": l3d, "confidence": lconf, "uv": l2d, "normal": lnormal,
             "visibility": lvis, "displacement": ldisp, "total": total,
             "points_l1": masked_mean(err3d.detach(), sup.has_points)}  # monitor: error without c
    return total, {k: float(v.detach()) for k, v in terms.items()}
