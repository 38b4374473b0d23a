"""What a method answers on one clip, as the benchmarks score it (`Answers`, `TrackAnswers`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class TrackAnswers:
    """Tracks as :func:`evaluate_clip` reads them (a :class:`d4rt.types.Tracks` is some):
    points_cam, points_world (N,T,3), visibility (N,T) probability."""

    points_cam: np.ndarray
    points_world: np.ndarray
    visibility: np.ndarray


@dataclass
class Answers:
    """What a method answers on one clip, as :func:`evaluate_clip` scores it: ``track``
    maps query rows (N,3) (t, x_px, y_px) to tracks (:class:`TrackAnswers`);
    cam_to_world (T,4,4); intrinsics (T,3,3) px, depth (T,H,W) and world points
    (T,H,W,3) where the method gives them; ``maps``: how a model decoded its maps
    (``sampling`` "dense" or "adaptive", ``tolerance`` when adaptive, ``queries`` decoded),
    None for answers not decoded (the ground-truth stand-ins)."""

    track: Callable[[np.ndarray], Any]
    cam_to_world: np.ndarray
    intrinsics: np.ndarray | None = None
    depth: np.ndarray | None = None
    points: np.ndarray | None = None
    maps: dict[str, Any] | None = None

    @classmethod
    def of(cls, rec, track: Callable[[np.ndarray], Any], maps: dict[str, Any] | None = None) -> Answers:
        """The answers of a :class:`d4rt.types.Reconstruction`, tracks from ``track`` (its
        Scene's), ``maps`` as the class says."""
        return cls(track, rec.cam_to_world, rec.intrinsics, rec.depth, rec.points, maps)
