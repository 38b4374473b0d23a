"""Loop closure of long videos: revisits between non-adjacent chunks, verified on the model's
points, then every chunk's Sim(3) re-estimated over a pose graph (Rust).

Detection. Each frame has an appearance descriptor from its chunk's encoding
(``model.describe_frames``: the D4RT model pools the scene tokens of the frame's temporal
slice; the oracle uses thumbnails). Descriptors are centred on the video's mean (what all
frames share says nothing about place) and normalised; for every pair of chunks at least two
apart, the most similar pair of their frames at least a chunk length apart in time is a
candidate when its cosine similarity reaches ``MIN_SIMILARITY``; the ``MAX_CANDIDATES``
most similar are verified.

Verification. The model cannot relate two separately encoded chunks, but it can encode a
short *bridge* clip made of a few frames of each (``n`` from chunk i around frame f_i, ``n``
from chunk j around f_j, n = max(2, tubelet length)), where queries do cross between them.
The frames give known-good correspondences: the same pixel of the same frame is the same
surface point in the bridge and in its chunk. So the points of the bridge's i-frames
(ALIGN_GRID pixels, in the bridge's first camera) and the same pixels decoded by chunk i
(its first camera) give the Sim(3) bridge → chunk i, exactly as overlapping chunks are
aligned; likewise bridge → chunk j; their composition is the loop's measurement chunk j →
chunk i. The loop is accepted when the model sees the same place in both — a fraction
``MIN_OVERLAP`` of the i-frames' grid points is visible in the j-frames (bridge queries
(u, v, t_i, t_j): their visibility) — and both fits are confident (not degenerate, RMS
residual at most ``MAX_RELATIVE_RMS`` of the points' spread).

Optimisation. Nodes are the chained chunk Sim(3)s; edges are the consecutive alignments and
the loops, each weighted by ``1 / max(relative RMS, RMS_FLOOR)²`` of its fit(s); chunk 0
stays fixed (:func:`d4rt.geometry.optimise_pose_graph`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from d4rt import geometry
from d4rt.pipeline.cameras import estimate_cameras
from d4rt.pipeline.decoding import decode, encode_frames
from d4rt.queries import frame_queries, grid_uv
from d4rt.types import Queries

#: grid of the points each frame contributes to a chunk alignment (overlaps, bridges)
ALIGN_GRID = (32, 32)
#: cosine similarity of centred frame descriptors a loop candidate must reach
MIN_SIMILARITY = 0.5
#: loop candidates verified per video, the most similar first
MAX_CANDIDATES = 16
#: fraction of one side's grid points the model must see in the other side's frames
MIN_OVERLAP = 0.3
#: largest fit RMS residual, as a fraction of the RMS spread of the fitted points
MAX_RELATIVE_RMS = 0.05
#: relative RMS below which a fit counts as exact when weighting the graph's edges
RMS_FLOOR = 1e-3

Sim3 = tuple[float, np.ndarray, np.ndarray]


def grid_points(model, encoded, frames, options, correction=None) -> tuple[np.ndarray, np.ndarray]:
    """(M,3) points of the ALIGN_GRID pixels of ``encoded`` frames ``frames`` in its first
    camera (moved by ``correction`` onto known intrinsics), and their (M,) confidences."""
    uv = grid_uv(*ALIGN_GRID)
    queries = Queries.cat([frame_queries(uv, t, t_cam=0) for t in frames])
    pred = decode(model, encoded, queries, batch_size=options.batch_size, autocast=options.autocast,
                  progress=False, correction=correction)
    return pred.points.numpy(), pred.confidence.numpy()


def relative_rms(fit, points: np.ndarray) -> float:
    """A fit's RMS residual over the RMS spread of the (M,3) points it maps onto."""
    spread = np.sqrt(np.mean(np.sum((points - points.mean(0)) ** 2, -1)))
    return float(np.asarray(fit.rms)) / max(float(spread), 1e-30)


def edge_weight(rms: float) -> float:
    return 1.0 / max(rms, RMS_FLOOR) ** 2


@dataclass
class Loop:
    """A verified revisit: chunk j's frames ``frames[1]``… show the place of chunk i's
    ``frames[0]``…; ``sim3`` maps chunk j into chunk i; ``rms`` is relative (the worse fit)."""

    chunks: tuple[int, int]
    frames: tuple[int, int]
    similarity: float
    overlap: float
    rms: float
    sim3: Sim3

    def report(self) -> dict:
        return {"chunks": list(self.chunks), "frames": list(self.frames), "similarity": round(self.similarity, 4),
                "overlap": round(self.overlap, 4), "rms": self.rms}


def candidates(descriptors: list[np.ndarray], chunks: list[tuple[int, int]],
               newest: bool = False) -> list[tuple[int, int, int, int, float]]:
    """(i, j, f_i, f_j, similarity) of chunk pairs j ≥ i + 2 whose most similar frames, at
    least a chunk length apart, reach MIN_SIMILARITY; the MAX_CANDIDATES most similar.
    ``descriptors[k]``: (frames of chunk k, D); ``newest``: only the pairs of the last chunk."""
    mean = sum(np.asarray(d, np.float64).sum(0) for d in descriptors) / sum(len(d) for d in descriptors)
    unit = []
    for d in descriptors:
        c = d - mean
        unit.append(c / np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12))
    gap = max(b - a for a, b in chunks)
    found = []
    for i, (a_i, b_i) in enumerate(chunks):
        for j in range(max(i + 2, len(chunks) - 1 if newest else 0), len(chunks)):
            a_j, b_j = chunks[j]
            sim = unit[i] @ unit[j].T
            apart = (np.arange(a_j, b_j)[None] - np.arange(a_i, b_i)[:, None]) >= gap
            if not apart.any():
                continue
            sim = np.where(apart, sim, -np.inf)
            x, y = np.unravel_index(np.argmax(sim), sim.shape)
            if sim[x, y] >= MIN_SIMILARITY:
                found.append((i, j, a_i + int(x), a_j + int(y), float(sim[x, y])))
    found.sort(key=lambda c: -c[4])
    return found[:MAX_CANDIDATES]


def _side(chunk: tuple[int, int], frame: int, n: int) -> range:
    """``n`` consecutive frames of ``chunk`` (local indices) from ``frame`` (global), kept inside."""
    a, b = chunk
    start = min(frame - a, b - a - n)
    return range(start, start + n)


def not_closable(model, num_chunks: int, aligned: bool) -> str | None:
    """Why loops cannot be closed over ``num_chunks`` chunks (None: they can)."""
    bridge = 2 * bridge_half(model)
    if num_chunks < 3:
        return "two chunks" if num_chunks == 2 else "one chunk"
    if not aligned:
        return "a chunk could not be aligned"
    if bridge > model.config.max_frames:
        return f"the model's clip is shorter than a bridge of {bridge} frames"
    return None


def bridge_half(model) -> int:
    """Frames a bridge clip takes from each side of a loop: max(2, the tubelet length)."""
    return max(2, getattr(model.config, "tubelet", (1,))[0])


def verify(model, options, candidate, chunks, frames_at, intrinsics_at, encoded, corrections) -> Loop | None:
    """The candidate (i, j, f_i, f_j, similarity) checked through a bridge clip (module doc)
    with chunks i and j ``encoded`` and their ``corrections`` onto known intrinsics (None:
    estimated); the Loop, or None when the model does not see one place or a fit is not
    confident. ``chunks``: every chunk's [start, stop); ``frames_at(ids)`` the (n,H,W,3)
    frames of global indices ``ids``, ``intrinsics_at(ids)`` their known (n,3,3) K (None:
    estimated), which move the bridge's points too, by its own correction. The bridge is one
    encoding more."""
    i, j, f_i, f_j, similarity = candidate
    n = bridge_half(model)
    side_i, side_j = _side(chunks[i], f_i, n), _side(chunks[j], f_j, n)
    ids = np.concatenate([np.asarray(side_i) + chunks[i][0], np.asarray(side_j) + chunks[j][0]])
    bridge = encode_frames(model, frames_at(ids), autocast=options.autocast)
    moved = None if intrinsics_at is None else estimate_cameras(
        model, bridge, intrinsics=intrinsics_at(ids), num_frames=2 * n, **options.camera_options).correction
    fits, worst = [], 0.0
    for local, chunk, correction, frames in zip((range(n), range(n, 2 * n)), encoded, corrections, (side_i, side_j)):
        here, conf_here = grid_points(model, chunk, frames, options, correction)
        there, conf_there = grid_points(model, bridge, local, options, moved)
        fit = geometry.align_chunks(here, there, conf_here, conf_there, keep_ratio=options.keep_ratio)
        if not bool(np.asarray(fit.ok)):
            return None
        fits.append(fit)
        worst = max(worst, relative_rms(fit, here))
    uv = grid_uv(*ALIGN_GRID)
    across = Queries.cat([Queries(uv, q.t_src, q.t_src + n, q.t_cam)
                          for q in (frame_queries(uv, t, t_cam=0) for t in range(n))])
    pred = decode(model, bridge, across, batch_size=options.batch_size, autocast=options.autocast, progress=False)
    overlap = float((pred.visibility > 0.5).float().mean())
    if overlap < MIN_OVERLAP or worst > MAX_RELATIVE_RMS:
        return None
    to_i, to_j = (geometry.sim3_to_matrix(f.scale, f.rotation, f.translation) for f in fits)
    z = geometry.matrix_to_sim3(to_i @ np.linalg.inv(to_j))
    return Loop((i, j), (f_i, f_j), similarity, overlap, worst, (float(z.scale), z.rotation, z.translation))


def optimise(chained: list[Sim3], pairwise: list[tuple[Sim3, float]], loops: list[Loop]) -> tuple[list[Sim3], dict]:
    """Chunk Sim(3)s (into chunk 0's frame) re-estimated from the consecutive alignments
    ``pairwise`` ((sim3 of chunk k+1 into chunk k, relative rms)) and the loops, and a
    JSON report of the correction."""
    edges = [(k, k + 1) for k in range(len(pairwise))] + [loop.chunks for loop in loops]
    measured = [p for p, _ in pairwise] + [loop.sim3 for loop in loops]
    weights = [edge_weight(r) for _, r in pairwise] + [edge_weight(loop.rms) for loop in loops]
    fit = geometry.optimise_pose_graph(stack(chained), np.array(edges), stack(measured), np.array(weights))
    solved = [(float(fit.scale[k]), fit.rotation[k], fit.translation[k]) for k in range(len(chained))]
    before = geometry.sim3_to_matrix(*stack(chained))
    after = geometry.sim3_to_matrix(*stack(solved))
    change = geometry.matrix_to_sim3(after @ np.linalg.inv(before))  # what it did to each chunk
    cos = (np.trace(change.rotation, axis1=1, axis2=2) - 1) / 2
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    moved = np.linalg.norm(after[:, :3, 3] - before[:, :3, 3], axis=1).max()
    extent = max(float(np.ptp(before[:, :3, 3], axis=0).max()), 1e-30)
    report = {
        "loops": [loop.report() for loop in loops],
        "iterations": fit.iterations, "cost": [fit.initial_cost, fit.final_cost],
        "correction": {"max_rotation_deg": float(angle.max()),
                       "max_translation": float(moved), "max_translation_relative": float(moved / extent),
                       "max_log_scale_change": float(np.abs(np.log(change.scale)).max())},
    }
    return solved, report


def stack(sims: list[Sim3]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """K Sim(3)s as (scales (K,), rotations (K,3,3), translations (K,3))."""
    return (np.array([s for s, _, _ in sims]), np.stack([r for _, r, _ in sims]), np.stack([t for _, _, t in sims]))
