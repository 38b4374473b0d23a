"""Long videos (paper appendix B): overlapping chunks aligned by Sim(3).

Each chunk's poses are estimated on its own with its first frame as world. Consecutive
chunks are aligned on the points of their shared frames (a coarse grid of the same pixels,
the most confident ``keep_ratio`` of them, Rust ``align_chunks``; with ``static_points`` only
those whose motion probability is at most 1/2 in both chunks), the pairwise Sim(3)s are
chained into chunk 0's frame, and the world is finally moved to the camera of the
reference frame. A frame belongs to the first chunk holding it. A lens (``camera_model``)
is fitted once, after the chunks, on every frame's camera grid (``lens="shared"``: one
lens for the whole video; "per_frame": each frame's own). The encoded chunks come
from a :class:`d4rt.pipeline.scene.Scene`, which keeps them within its memory budget.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from d4rt import geometry
from d4rt.geometry import invert_rigid
from d4rt.pipeline import loops
from d4rt.pipeline.cameras import Cameras, LensSamples, fit_cameras, with_intrinsics
from d4rt.pipeline.maps import FrameMaps, decode_maps
from d4rt.pipeline.motion import static_weights
from d4rt.pipeline.tracking import DenseSweep, SceneTracker, Tracker
from d4rt.queries import grid_uv


def plan_chunks(num_frames: int, length: int, overlap: int) -> list[tuple[int, int]]:
    """[start, stop) frame ranges of chunks of ``length`` frames, consecutive ones sharing
    at least ``overlap`` frames; the last chunk ends at the last frame."""
    if length < 2:
        raise ValueError(f"chunk_length must be at least 2, got {length}")
    if not 1 <= overlap < length:
        raise ValueError(f"overlap must be in [1, chunk_length - 1] = [1, {length - 1}], got {overlap}")
    if num_frames <= length:
        return [(0, num_frames)]
    starts = list(range(0, num_frames - length, length - overlap)) + [num_frames - length]
    return [(s, s + length) for s in starts]


@dataclass
class Alignment:
    """A chunked video's cameras and chunk Sim(3)s: ``cameras`` of every frame (world =
    camera of the reference frame), ``chained`` (s, R, t) per chunk into chunk 0's frame,
    ``to_reference`` (4,4) from chunk 0's frame into the world, ``corrections`` per chunk
    onto known intrinsics (its frames' (T_k,3,3) maps; None when estimated), ``loop_closure``
    the report of :mod:`d4rt.pipeline.loops` (None unless asked for)."""

    cameras: Cameras
    chained: list[tuple[float, np.ndarray, np.ndarray]]
    to_reference: np.ndarray
    corrections: list[np.ndarray | None]
    loop_closure: dict | None = None


class ChunkChain:
    """Chunks aligned one after another, each to the one before: the state of the long-video
    alignment that a stream keeps (the previous chunk, encoded, and the running Sim(3) into
    chunk 0's frame). ``add`` a chunk's encoding and frame range [start, stop) in order."""

    def __init__(self, model, options):
        self.model, self.options = model, options
        self.pairwise: list[tuple[tuple[float, np.ndarray, np.ndarray], float]] = []  # (Sim(3), relative rms)
        self.chained: tuple[float, np.ndarray, np.ndarray] = (1.0, np.eye(3), np.zeros(3))  # the last chunk's
        self.aligned = True  # every chunk so far aligned to the one before
        self.count = 0  # chunks added
        self.previous = None  # (encoded, start, stop, correction) of the last chunk added

    def add(self, encoded, start: int, stop: int, intrinsics: np.ndarray | None = None):
        """(cameras with its first frame as world, their LensSamples) of the chunk of frames
        [start, stop), aligned on the frames it shares with the chunk added before (its Sim(3)
        into chunk 0's frame is then ``chained``); ``intrinsics`` (stop−start,3,3): known."""
        model, options = self.model, self.options
        cams, samples = fit_cameras(model, encoded, reference=0, intrinsics=intrinsics, **options.pose_options)
        if self.previous is not None:
            before, a, b, correction = self.previous
            shared = range(start - a, b - a)
            there = (*loops.grid_points(model, before, shared, options, correction),
                     _still(model, before, shared, options))
            here = (*loops.grid_points(model, encoded, range(b - start), options, cams.correction),
                    _still(model, encoded, range(b - start), options))
            keep = there[2] & here[2]
            fit = geometry.align_chunks(there[0][keep], here[0][keep], there[1][keep], here[1][keep],
                                        keep_ratio=options.keep_ratio)
            k = self.count
            if not bool(np.asarray(fit.ok)):
                warnings.warn(f"chunk {k} could not be aligned to chunk {k - 1} (degenerate overlap); "
                              f"the cameras of chunks >= {k} are flagged", stacklevel=3)
            sim3 = float(np.asarray(fit.scale)), np.asarray(fit.rotation), np.asarray(fit.translation)
            self.pairwise.append((sim3, loops.relative_rms(fit, there[0][keep])))
            self.aligned = self.aligned and bool(np.asarray(fit.ok))
            self.chained = _compose(self.chained, sim3)
        self.previous = (encoded, start, stop, cams.correction)
        self.count += 1
        return cams, samples


def align(scene) -> Alignment:
    """Cameras of each chunk of ``scene`` (a :class:`d4rt.pipeline.scene.Scene`) with its
    first frame as world, consecutive chunks aligned on the points of their shared frames
    (:class:`ChunkChain`), chained into chunk 0's frame (with ``loop_closure``: then
    optimised over a pose graph with the revisits found, :mod:`d4rt.pipeline.loops`) and
    moved to the camera of the reference frame. A frame's camera comes from the first chunk
    holding it; a lens model is fitted on the camera grids of all frames together
    (:func:`with_intrinsics`). Known intrinsics are each chunk's, its points moved onto them
    before the alignment."""
    num_frames, chunks, options, given = scene.num_frames, scene.chunks, scene.options, scene.given_intrinsics
    intrinsics = np.zeros((num_frames, 3, 3))
    local = np.zeros((num_frames, 4, 4))  # each frame's camera in its chunk's frame
    ok = np.zeros(num_frames, bool)
    corrections, descriptors, samples, chained = [], [], [], []
    if options.loop_closure and not callable(getattr(scene.model, "describe_frames", None)):
        raise TypeError(f"loop_closure needs a model with describe_frames(encoded) -> (T, D) frame descriptors; "
                        f"{type(scene.model).__name__} has none")
    chain = ChunkChain(scene.model, options)
    for k, (a, b) in enumerate(chunks):
        encoded = scene.chunk(k)
        cams, chunk_samples = chain.add(encoded, a, b, None if given is None else given[a:b])
        corrections.append(cams.correction)
        chained.append(chain.chained)
        mine = _owned(chunks, k)
        intrinsics[mine], local[mine] = cams.intrinsics[mine - a], cams.cam_to_world[mine - a]
        samples.append(chunk_samples.frames(mine - a))
        ok[mine] = cams.ok[mine - a] & chain.aligned
        if options.loop_closure:
            descriptors.append(np.asarray(scene.model.describe_frames(encoded))[:b - a])
    report = None
    if options.loop_closure:
        chained, report = _close_loops(scene, chained, chain.pairwise, descriptors, corrections, chain.aligned)
    cam_to_world = np.zeros((num_frames, 4, 4))
    for k in range(len(chunks)):
        mine = _owned(chunks, k)
        cam_to_world[mine] = geometry.apply_sim3_to_poses(*chained[k], local[mine])
    to_reference = invert_rigid(cam_to_world[scene.reference])
    cam_to_world = to_reference @ cam_to_world
    cameras = with_intrinsics(Cameras(intrinsics=intrinsics, world_to_cam=invert_rigid(cam_to_world),
                                      cam_to_world=cam_to_world, ok=ok),
                              LensSamples.cat(samples), options.camera_model, options.lens, options.square_pixels,
                              video_size=scene.video_size)
    return Alignment(cameras, chained, to_reference, corrections, report)


def _close_loops(scene, chained, pairwise, descriptors, corrections, aligned: bool):
    """Chained chunk Sim(3)s after loop closure, and the report (``loops`` found, the
    candidates checked, the correction applied)."""
    why = loops.not_closable(scene.model, len(scene.chunks), aligned)
    if why:
        return chained, {"loops": [], "candidates": 0, "skipped": why}
    found = loops.candidates(descriptors, scene.chunks)
    known = scene.given_intrinsics
    verified = []
    for c in found:
        scene.encodes += 1  # the bridge
        loop = loops.verify(scene.model, scene.options, c, scene.chunks, scene.frames.__getitem__,
                            None if known is None else known.__getitem__, [scene.chunk(c[0]), scene.chunk(c[1])],
                            [corrections[c[0]], corrections[c[1]]])
        if loop is not None:
            verified.append(loop)
    if not verified:
        return chained, {"loops": [], "candidates": len(found)}
    solved, report = loops.optimise(chained, pairwise, verified)
    return solved, {"candidates": len(found), **report}


def _owned(chunks: list[tuple[int, int]], k: int) -> np.ndarray:
    """The frames chunk k answers for: those not in an earlier chunk."""
    a, b = chunks[k]
    return np.arange(a if k == 0 else chunks[k - 1][1], b)


def decode_chunked_maps(scene, maps: FrameMaps, bar, tolerance: float | None = None) -> None:
    """Each chunk's maps of the frames it answers for (overlap frames come from the earlier
    chunk), moved by its chained Sim(3) and then into the world, in place frame by frame;
    ``tolerance``: adaptive maps (:func:`~d4rt.pipeline.maps.decode_maps`)."""
    alignment = scene.alignment()
    for k, (a, b) in enumerate(scene.chunks):
        mine = _owned(scene.chunks, k)
        decode_maps(scene.model, scene.chunk(k), maps, frames=mine - a, rows=mine, reference=0,
                    decode_options=scene.decode_options(k), num_frames=b - a, sim3=alignment.chained[k], bar=bar,
                    tolerance=tolerance, images=scene.frames[a:b])
    if maps.points is not None:
        m = alignment.to_reference
        r, t = m[:3, :3].astype(np.float32), m[:3, 3].astype(np.float32)
        for row in maps.points:  # in place, one frame at a time
            row[...] = row @ r.T + t


def _still(model, encoded, frames, options) -> np.ndarray:
    """(M,) bool of the ALIGN_GRID pixels of ``encoded`` frames ``frames``: still (motion
    probability at most 1/2) with ``options.static_points``, else all."""
    uv = grid_uv(*loops.ALIGN_GRID)
    if not options.static_points:
        return np.ones(len(frames) * len(uv), bool)
    weights = static_weights(model, encoded, uv, frames, encoded.num_frames, batch_size=options.batch_size,
                             autocast=options.autocast, progress=False)
    return weights.reshape(-1) >= 0.5


def _compose(first, then) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) of ``first`` ∘ ``then``, Sim(3)s as (s, R, t): the product the Rust chain
    forms for each next chunk (chaining k transforms one at a time gives its same numbers)."""
    chained = geometry.chain_sim3(*(np.array([first[i], then[i]]) for i in range(3)))
    return float(chained.scale[2]), np.asarray(chained.rotation[2]), np.asarray(chained.translation[2])


class ChunkedTracker(Tracker):
    """Tracks across chunks: a point is tracked in its home chunk (the first holding its
    source frame), then handed to the next (previous) chunk at its most visible position
    in their shared frames, and so on to both ends of the video. A point not visible in
    any shared frame cannot be handed on: its frames beyond are NaN with visibility 0."""

    visibility_threshold = 0.5

    def __init__(self, scene):
        alignment = scene.alignment()
        self.scene, self.model, self.chunks = scene, scene.model, scene.chunks
        self.chained, self.to_reference = alignment.chained, alignment.to_reference
        self.cameras = scene.cameras
        self.num_frames, self.height, self.width = scene.frames.shape[:3]
        self.queries_issued = 0  # track queries decoded so far, over all calls

    def _tracker(self, k: int) -> SceneTracker:
        """Chunk k's tracker, on the scene's encoded chunk (kept within its memory budget)."""
        a, b = self.chunks[k]
        return SceneTracker(self.model, self.scene.chunk(k), reference=0,
                            decode_options=self.scene.decode_options(k), num_frames=b - a)

    def decode_tracks(self, uv: torch.Tensor, t_src: torch.Tensor, world: bool = True,
                      progress: bool = True) -> dict:
        """Same contract as SceneTracker.decode_tracks, over the whole video: a forward sweep
        over the chunks, then a backward one for points whose home chunk is not the first."""
        block = _Block(self, uv, t_src, world, progress)
        for k in range(len(self.chunks)):
            block.forward(k)
        for k in range(len(self.chunks) - 2, -1, -1):
            block.backward(k)
        return block.out

    def dense_sweep(self, world: bool) -> ChunkedSweep:
        return ChunkedSweep(self, world)

    def _decode(self, out, written, seeds, idx, k, world, progress):
        a, b = self.chunks[k]
        if idx.size == 0:
            return {}
        raw = self._tracker(k).decode_tracks(seeds[0][idx], seeds[1][idx] - a, world=world, progress=progress)
        self.queries_issued += idx.size * (b - a) * (2 if world else 1)
        self._write(out, written, raw, idx, k)
        return raw

    def _handoff(self, seeds, raw, idx, k, neighbour):
        """Reseed points idx for chunk ``neighbour`` at their most visible shared frame."""
        if idx.size == 0 or not 0 <= neighbour < len(self.chunks):
            return
        a, b = self.chunks[k]
        na, nb = self.chunks[neighbour]
        lo, hi = max(a, na), min(b, nb)
        uv = raw["uv"][:, lo - a:hi - a]
        score = np.where(((uv >= 0) & (uv <= 1)).all(-1), raw["visibility"][:, lo - a:hi - a], -1.0)
        best = score.argmax(axis=1)
        rows = np.arange(idx.size)
        seeds[0][idx] = torch.from_numpy(uv[rows, best])
        seeds[1][idx] = torch.from_numpy(lo + best)
        seeds[2][idx] = score[rows, best] > self.visibility_threshold

    def _write(self, out, written, raw, idx, k):
        """Store chunk k's tracks of points idx in global units, first writer wins."""
        a, b = self.chunks[k]
        s, r, t = self.chained[k]
        free = ~written[idx][:, a:b]
        rows, cols = np.nonzero(free)
        g_rows, g_cols = idx[rows], a + cols
        out["points_cam"][g_rows, g_cols] = s * raw["points_cam"][rows, cols]
        out["uv"][g_rows, g_cols] = raw["uv"][rows, cols]
        out["visibility"][g_rows, g_cols] = raw["visibility"][rows, cols]
        out["confidence"][g_rows, g_cols] = raw["confidence"][rows, cols]
        if out["points_world"] is not None:
            p = geometry.apply_sim3(s, r, t, raw["points_world"][rows, cols])
            m = self.to_reference
            out["points_world"][g_rows, g_cols] = p @ m[:3, :3].T + m[:3, 3]
        written[g_rows, g_cols] = True


class _Block:
    """Tracks of N points across the chunks, decoded one chunk at a time: the outputs over
    the whole video and the hand-off seeds (normalised uv, global t, still tracked) of each
    direction. ``forward(k)`` for k = 0, 1, … then ``backward(k)`` for k = K−2, …, 0."""

    def __init__(self, tracker: ChunkedTracker, uv: torch.Tensor, t_src: torch.Tensor, world: bool,
                 progress: bool):
        n, num_frames = uv.shape[0], tracker.num_frames
        stops = np.array([b for _, b in tracker.chunks])
        self.tracker, self.world, self.progress = tracker, world, progress
        self.home = np.searchsorted(stops, t_src.numpy(), side="right")
        self.out = {
            "points_cam": np.full((n, num_frames, 3), np.nan, np.float32),
            "uv": np.full((n, num_frames, 2), np.nan, np.float32),
            "visibility": np.zeros((n, num_frames), np.float32),
            "confidence": np.zeros((n, num_frames), np.float32),
            "points_world": np.full((n, num_frames, 3), np.nan, np.float32) if world else None,
        }
        self.written = np.zeros((n, num_frames), bool)
        self.ahead = [uv.clone(), t_src.clone(), np.ones(n, bool)]
        self.behind = [uv.clone(), t_src.clone(), np.ones(n, bool)]

    def forward(self, k: int) -> tuple[np.ndarray, dict]:
        """Decode chunk k for the points at home there or handed on from before; returns
        (their indices, chunk k's raw outputs)."""
        tr = self.tracker
        idx = np.flatnonzero((self.home <= k) & self.ahead[2])
        raw = tr._decode(self.out, self.written, self.ahead, idx, k, self.world, self.progress)
        tr._handoff(self.ahead, raw, idx, k, k + 1)
        mine = self.home[idx] == k
        tr._handoff(self.behind, {key: v[mine] for key, v in raw.items() if v is not None},
                    idx[mine], k, k - 1)
        return idx, raw

    def backward(self, k: int) -> None:
        """Decode chunk k for points whose home chunk comes later."""
        tr = self.tracker
        idx = np.flatnonzero((self.home > k) & self.behind[2])
        raw = tr._decode(self.out, self.written, self.behind, idx, k, self.world, self.progress)
        tr._handoff(self.behind, raw, idx, k, k - 1)


class ChunkedSweep(DenseSweep):
    """Algorithm 1 over a chunked video, each chunk encoded once in the forward sweep: in
    chunk k the tracks started before are continued, then rounds seed the frames not yet
    covered up to the chunk's end; a final backward sweep extends the tracks started in
    later chunks to the frames before them (each chunk but the last encoded once more).
    Encode calls per ``track_all``: at most 2K − 1 for K chunks, however many rounds."""

    def __init__(self, tracker: ChunkedTracker, world: bool):
        super().__init__(tracker, world)
        self.k, self.issued_before = 0, tracker.queries_issued

    def stages(self) -> Iterator[int]:
        for k, (_, stop) in enumerate(self.tracker.chunks):
            self.k = k
            yield stop

    def _full(self, idx: np.ndarray, raw: dict) -> tuple[np.ndarray, np.ndarray]:
        """Chunk k's (uv, visibility) of points idx spread over the whole video's frames."""
        a, b = self.tracker.chunks[self.k]
        uv = np.zeros((idx.size, self.tracker.num_frames, 2), np.float32)
        visibility = np.zeros((idx.size, self.tracker.num_frames), np.float32)
        if idx.size:
            uv[:, a:b], visibility[:, a:b] = raw["uv"], raw["visibility"]
        return uv, visibility

    def continued(self) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for block in self.blocks:
            idx, raw = block.forward(self.k)
            if idx.size:  # some of the block's points reached this chunk
                yield self._full(idx, raw)

    def start(self, uv: torch.Tensor, t_src: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        block = _Block(self.tracker, uv, t_src, self.world, progress=False)  # the dense bar counts it
        self.blocks.append(block)
        return self._full(*block.forward(self.k))

    def finish(self) -> list[dict]:
        for k in range(len(self.tracker.chunks) - 2, -1, -1):
            for block in self.blocks:
                block.backward(k)
        self.queries = self.tracker.queries_issued - self.issued_before
        return [block.out for block in self.blocks]
