"""A benchmark's summary from its clips' scores, averaged as each protocol does."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from d4rt.eval import depth as depth_metrics
from d4rt.eval import pose as pose_metrics
from d4rt.eval.benchmarks import BenchmarkSpec
from d4rt.eval.tracking3d import average_by_source


def _mean(values: Iterable[float]) -> float:
    vals = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(vals)) if vals else float("nan")


def aggregate(per_sequence: Sequence[dict[str, Any]], spec: BenchmarkSpec) -> dict[str, Any]:
    """Benchmark summary, each part as its protocol averages:
    depth weighted by valid pixels (CUT3R); pose a plain mean over non-degenerate sequences
    (count of degenerate ones reported); AUC over the pooled pairs of all sequences (VGGT
    pools a category's pairs), ``auc_{τ}`` under VGGT's protocol and
    ``auc_{τ}_mapanything`` under MapAnything's; focal errors a plain mean of the
    per-sequence medians; camera- and world-frame tracks mean per source then over
    sources (TAPVid-3D; St4RTrack reports each source); point clouds plain mean; PDBE (per
    alignment) the mean over every scored frame; ``maps`` (how the maps were decoded, where
    the answers say) the first sequence's sampling — a run has one — and every one's queries summed."""
    summary: dict[str, Any] = {"num_sequences": len(per_sequence)}
    maps = [s["maps"] for s in per_sequence if "maps" in s]
    if maps:
        summary["maps"] = {**maps[0], "queries": sum(m["queries"] for m in maps)}
    with_depth = [s for s in per_sequence if "depth" in s]
    if with_depth:
        summary["depth"] = {a: depth_metrics.weighted_average(s["depth"][a] for s in with_depth)
                            for a in spec.depth_alignments
                            if any(s["depth"][a]["valid_pixels"] for s in with_depth)}
    with_edges = [s["depth_boundaries"] for s in per_sequence if "depth_boundaries" in s]
    if with_edges:  # per alignment, the mean over every scored frame
        summary["depth_boundaries"] = {}
        for a in spec.depth_alignments:
            rows = [s[a] for s in with_edges if s[a]["frames"]]
            frames = sum(r["frames"] for r in rows)
            if frames:
                summary["depth_boundaries"][a] = {"pdbe_acc": sum(r["pdbe_acc"] * r["frames"] for r in rows) / frames,
                                                  "frames": frames}
    with_pose = [s for s in per_sequence if "pose" in s]
    if with_pose:
        ok = [s["pose"] for s in with_pose if not s["pose"]["degenerate"]]
        pose = {k: _mean(p[k] for p in ok) for k in ("ate", "rpe_trans", "rpe_rot_deg")}
        pose["degenerate_sequences"] = len(with_pose) - len(ok)
        with_pairs = [s for s in with_pose if "pose_pairs" in s]
        for protocol in pose_metrics.PROTOCOLS if with_pairs else ():  # auc_{τ} (VGGT), auc_{τ}_mapanything
            pairs = [s["pose_pairs"][protocol] for s in with_pairs]
            r = np.concatenate([p["rot_deg"] for p in pairs])
            t = np.concatenate([p["trans_deg"] for p in pairs])
            suffix = "" if protocol == "vggt" else f"_{protocol}"
            for tau in (5, 15, 30):
                pose[f"auc_{tau}{suffix}"] = pose_metrics.pose_auc(r, t, tau)
        summary["pose"] = pose
    with_tracks = [s for s in per_sequence if "tracks" in s]
    if with_tracks:
        summary["tracks"] = {
            sc: average_by_source((s["source"], s["tracks"][sc]) for s in with_tracks)
            for sc in spec.tracking_scalings
        }
    with_world = [s for s in per_sequence if "world_tracks" in s]
    if with_world:
        summary["world_tracks"] = average_by_source(
            (s["source"], {k: s["world_tracks"][k] for k in ("apd", "epe", "l1")})
            for s in with_world)
    rows = [s["intrinsics"] for s in per_sequence if "intrinsics" in s]
    if rows:
        summary["intrinsics"] = {k: _mean(r[k] for r in rows) for k in rows[0]}
    rows = [s["pointcloud"] for s in per_sequence if "pointcloud" in s]
    if rows:
        summary["pointcloud"] = {k: _mean(r[k] for r in rows) for k in ("l1", "epe")}
    return summary
