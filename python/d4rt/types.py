"""Data types shared by the model, the data generators, the pipeline and training.

A query ``(u, v, t_src, t_tgt, t_cam)`` asks: where, at time ``t_tgt`` and in the camera
frame of ``t_cam``, is the surface point seen at ``(u, v)`` in frame ``t_src``?
Conventions (../shared/DESIGN.md): u, v in [0, 1] over the original frame, pixel (x, y)
has its centre at ((x+0.5)/W, (y+0.5)/H); frames are indexed from 0; OpenCV camera axes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class Queries:
    """A set of queries; any leading batch shape ``...`` (e.g. (M,) or (B, M)).

    uv: (..., 2) float, normalised image coordinates in [0, 1].
    t_src, t_tgt, t_cam: (...) int64 frame indices.
    """

    uv: torch.Tensor
    t_src: torch.Tensor
    t_tgt: torch.Tensor
    t_cam: torch.Tensor

    def __len__(self) -> int:
        return self.t_src.shape[-1]

    @property
    def shape(self) -> torch.Size:
        return self.t_src.shape

    def __getitem__(self, index) -> Queries:
        return Queries(*(getattr(self, f.name)[index] for f in fields(self)))

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Queries:
        return Queries(*(getattr(self, f.name).to(device, non_blocking=non_blocking) for f in fields(self)))

    def pin_memory(self) -> Queries:
        return Queries(*(getattr(self, f.name).pin_memory() for f in fields(self)))

    @staticmethod
    def cat(parts: list[Queries]) -> Queries:
        """Concatenate along the (last) query axis."""
        return Queries(
            uv=torch.cat([p.uv for p in parts], dim=-2),
            t_src=torch.cat([p.t_src for p in parts], dim=-1),
            t_tgt=torch.cat([p.t_tgt for p in parts], dim=-1),
            t_cam=torch.cat([p.t_cam for p in parts], dim=-1),
        )


@dataclass
class Prediction:
    """Decoded outputs for a set of queries, batch shape ``...`` as the queries.

    points: (..., 3) 3D point at t_tgt in the camera frame of t_cam (model units).
    uv: (..., 2) normalised 2D position of that point in frame t_tgt.
    normal: (..., 3) surface normal in t_cam axes (unit length).
    visibility_logit: (...) logit that the point is visible in frame t_tgt.
    displacement: (..., 3) P(t_tgt) - P(t_src), in t_cam axes.
    confidence: (...) strictly positive, higher is better.
    """

    points: torch.Tensor
    uv: torch.Tensor
    normal: torch.Tensor
    visibility_logit: torch.Tensor
    displacement: torch.Tensor
    confidence: torch.Tensor

    @property
    def visibility(self) -> torch.Tensor:
        """(...) probability in [0, 1] that the point is visible at t_tgt."""
        return torch.sigmoid(self.visibility_logit)

    def __getitem__(self, index) -> Prediction:
        return Prediction(*(getattr(self, f.name)[index] for f in fields(self)))

    @staticmethod
    def cat(parts: list[Prediction]) -> Prediction:
        """Concatenate along the (last) query axis."""
        out = {}
        for f in fields(Prediction):
            vectors = parts[0].__dict__[f.name].dim() > parts[0].confidence.dim()
            out[f.name] = torch.cat([getattr(p, f.name) for p in parts], dim=-2 if vectors else -1)
        return Prediction(**out)
