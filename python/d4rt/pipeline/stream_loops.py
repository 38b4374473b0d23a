"""Loop closure of a live stream (:mod:`d4rt.pipeline.stream`), as a correction of the past.

As each chunk arrives, its frames' descriptors are compared with those of every chunk at
least two before (:func:`d4rt.pipeline.loops.candidates`, centred on the mean of the frames
so far); the ``MAX_STREAM_CANDIDATES`` most similar pairs are verified through a bridge clip
(:func:`d4rt.pipeline.loops.verify`: the earlier chunk encoded again from its frames, which
the stream spools to disk, :class:`FrameSpool`). When a revisit is found, every chunk's
Sim(3) is re-estimated over the pose graph of the consecutive alignments and all the loops
found so far (chunk 0 fixed), the new chunk is answered in the corrected world and its step
carries a :class:`StreamCorrection`: for every earlier frame its corrected camera and the
Sim(3) that moves what the stream gave for that frame into the corrected world. Later
chunks chain on from the corrected one.

Unlike the rest of a stream, what loop closure keeps grows with its length, though little:
per frame its descriptor (the model's D numbers) and camera (128 bytes) in memory, per chunk
its Sim(3)s, and the frames on disk (H·W·3 bytes each, uint8).
"""

from __future__ import annotations

import tempfile
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from d4rt import geometry
from d4rt.atomic import atomic_path, recorded_in, recording
from d4rt.pipeline import loops
from d4rt.pipeline.decoding import encode_frames

#: loop candidates verified per new chunk, the most similar first
MAX_STREAM_CANDIDATES = 4

Sim3 = loops.Sim3


@dataclass
class StreamCorrection:
    """A loop closure found at a step: the frames answered before it, corrected.

    frames (N,) those frames (0 … N−1); world_to_cam (N,4,4) their corrected cameras;
    scale (N,), rotation (N,3,3), translation (N,3): per frame the Sim(3) ``s R p + t``
    taking what the stream first gave for that frame in the world (its map's points, its
    tracks' world points there) into the corrected world — its depths and camera-frame points
    scale by ``s``; a later correction again starts from what the stream first gave.
    report: the loops found so far and what the pose graph changed (:func:`loops.optimise`).
    """

    frames: np.ndarray
    world_to_cam: np.ndarray
    scale: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    report: dict

    def move(self, frame: int, points: np.ndarray) -> np.ndarray:
        """(…,3) world points the stream gave on ``frame`` in the corrected world."""
        return geometry.apply_sim3(self.scale[frame], self.rotation[frame], self.translation[frame],
                                   np.asarray(points))

    def corrected(self, rec):
        """The :class:`~d4rt.types.Reconstruction` ``rec`` of frames 0 … T−1 as the stream
        gave them, its first N frames (this correction's) corrected: cameras, depth, points."""
        n = len(self.frames)
        world_to_cam = np.concatenate([self.world_to_cam, rec.world_to_cam[n:]])
        changes = {"world_to_cam": world_to_cam}
        if rec.depth is not None:
            changes["depth"] = np.concatenate([rec.depth[:n] * self.scale[:n, None, None].astype(np.float32),
                                               rec.depth[n:]])
        if rec.points is not None:
            points = rec.points.copy()
            for t in range(n):
                finite = np.isfinite(points[t]).all(-1)
                points[t][finite] = self.move(t, points[t][finite])
            changes["points"] = points
        return replace(rec, **changes)

    def corrected_tracks(self, tracks):
        """:class:`~d4rt.types.Tracks` over frames 0 … T−1 as the stream gave them, their
        first N frames corrected: world points moved, camera-frame points scaled."""
        n = len(self.frames)
        cam, world = tracks.points_cam.copy(), None
        cam[:, :n] *= self.scale[None, :n, None].astype(cam.dtype)
        if tracks.points_world is not None:
            world = tracks.points_world.copy()
            for t in range(min(n, world.shape[1])):
                finite = np.isfinite(world[:, t]).all(-1)
                world[finite, t] = self.move(t, world[finite, t])
        return replace(tracks, points_cam=cam, points_world=world)


class FrameSpool:
    """A stream's frames on disk, in ``folder`` (None: a temporary folder, removed with the
    spool): ``frames_<first>.npy`` holds frames [first, first + n) of one step,
    ``descriptors_<k>.npy`` chunk k's frame descriptors (written once, not in every state).
    Written atomically and recorded as d4rt's (:func:`d4rt.atomic.recorded_in`: in the spool
    folder, or in the output folder holding it); a file of the user's there is refused."""

    def __init__(self, folder: str | Path | None = None):
        self._temporary = tempfile.TemporaryDirectory(prefix="d4rt-stream-") if folder is None else None
        self.folder = Path(folder if folder is not None else self._temporary.name)
        self.parts: dict[int, int] = {}  # first frame -> frames in its file

    def path(self, first: int) -> Path:
        return self.folder / f"frames_{first:06d}.npy"

    def write(self, first: int, frames: np.ndarray) -> None:
        self._save(self.path(first), frames)
        self.parts[first] = len(frames)

    def write_descriptors(self, chunk: int, descriptors: np.ndarray) -> None:
        self._save(self._descriptors_path(chunk), descriptors)

    def descriptors(self, chunks: int) -> list[np.ndarray]:
        """The descriptors of chunks 0 … ``chunks``−1 an earlier stream spooled here."""
        paths = [self._descriptors_path(k) for k in range(chunks)]
        missing = [p.name for p in paths if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"loop closure goes on from the descriptors the stream spooled; {self.folder} "
                                    f"lacks {missing[0]}: give the spool folder of the stream resumed")
        return [np.load(p) for p in paths]

    def _descriptors_path(self, chunk: int) -> Path:
        return self.folder / f"descriptors_{chunk:05d}.npy"

    def _save(self, path: Path, array: np.ndarray) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        owner = nullcontext() if recording(path) else recorded_in(self.folder)  # a user's file is never replaced
        with owner, atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.save(f, array)

    def reopen(self, count: int) -> None:
        """Take on the files of the frames before ``count`` an earlier stream spooled here;
        FileNotFoundError naming the folder when some are missing."""
        self.parts = {}
        for path in self.folder.glob("frames_*.npy"):
            first = int(path.stem.partition("_")[2])
            if first < count:
                self.parts[first] = int(np.load(path, mmap_mode="r").shape[0])
        covered = sum(min(n, count - first) for first, n in self.parts.items())
        if covered != count:
            raise FileNotFoundError(f"loop closure goes on from the frames the stream spooled; {self.folder} holds "
                                    f"{covered} of its {count} frames: give the spool folder of the stream resumed")

    def __getitem__(self, ids) -> np.ndarray:
        """The frames of global indices ``ids`` (a slice or an int array), stacked."""
        ids = np.arange(ids.start, ids.stop) if isinstance(ids, slice) else np.asarray(ids)
        firsts = np.array(sorted(self.parts))
        owner = firsts[np.searchsorted(firsts, ids, side="right") - 1]
        out = []
        for first in np.unique(owner):
            part = np.load(self.path(int(first)), mmap_mode="r")
            out.append((np.flatnonzero(owner == first), part[ids[owner == first] - first]))
        frames = np.empty((len(ids), *out[0][1].shape[1:]), out[0][1].dtype)
        for rows, values in out:
            frames[rows] = values
        return frames


class StreamLoops:
    """Loop closure's state over a stream (see the module): per chunk its range, frame
    descriptors, correction onto known intrinsics, the Sim(3) it was answered with and the
    current (corrected) one; per frame its camera as first given and its chunk; the loops.
    ``chain``: the stream's :class:`~d4rt.pipeline.longvideo.ChunkChain`, corrected in place;
    ``intrinsics_at(ids)``: known (n,3,3) K of frames ``ids`` (None: estimated)."""

    def __init__(self, model, options, chain, intrinsics_at, spool: FrameSpool):
        if not callable(getattr(model, "describe_frames", None)):
            raise TypeError(f"loop_closure needs a model with describe_frames(encoded) -> (T, D) frame descriptors; "
                            f"{type(model).__name__} has none")
        self.model, self.options, self.chain = model, options, chain
        self.intrinsics_at, self.spool = intrinsics_at, spool
        self.chunks: list[tuple[int, int]] = []
        self.descriptors: list[np.ndarray] = []
        self.corrections: list[np.ndarray | None] = []
        self.answered: list[Sim3] = []  # the Sim(3) into chunk 0's frame each chunk's step used
        self.current: list[Sim3] = []  # the same after the loop closures so far
        self.loops: list[loops.Loop] = []
        self.poses: list[np.ndarray] = []  # per step, its frames' cam_to_world (F,4,4) as first given

    def close(self, encoded, start: int, first: int, frames: np.ndarray, correction,
              to_reference: np.ndarray | None) -> StreamCorrection | None:
        """After ``chain.add`` of the chunk of ``frames`` [start, stop) (new from ``first``,
        ``correction`` onto known intrinsics or None): spool its new frames, look for
        revisits of earlier chunks and, when found, correct the chain's Sim(3) and return the
        correction of frames [0, first) (``to_reference``: chunk 0's frame to the world)."""
        chain = self.chain
        stop = start + len(frames)
        self.spool.write(first, frames[first - start:])
        self.chunks.append((start, stop))
        self.descriptors.append(np.asarray(self.model.describe_frames(encoded))[:stop - start])
        self.spool.write_descriptors(len(self.chunks) - 1, self.descriptors[-1])
        self.corrections.append(correction)
        self.current.append(chain.chained)
        if loops.not_closable(self.model, len(self.chunks), chain.aligned):
            return None
        found = loops.candidates(self.descriptors, self.chunks, newest=True)[:MAX_STREAM_CANDIDATES]
        verified = [loop for c in found if (loop := self._verify(c, encoded)) is not None]
        if not verified:
            return None
        self.loops += verified
        self.current, report = loops.optimise(self.current, chain.pairwise, self.loops)
        chain.chained = self.current[-1]
        return self._correction(to_reference, {"candidates": len(found), **report})

    def record(self, cam_to_world: np.ndarray) -> None:
        """The step of the last chunk answered its new frames' cameras ``cam_to_world``
        (F,4,4), with the chain's Sim(3)."""
        self.answered.append(self.chain.chained)
        self.poses.append(cam_to_world)

    def _verify(self, candidate, encoded) -> loops.Loop | None:
        i = candidate[0]
        earlier = encode_frames(self.model, self.spool[slice(*self.chunks[i])], autocast=self.options.autocast,
                                patches=self.options.patches)
        return loops.verify(self.model, self.options, candidate, self.chunks, self.spool.__getitem__,
                            self.intrinsics_at, [earlier, encoded], [self.corrections[i], self.corrections[-1]])

    def _correction(self, to_reference: np.ndarray, report: dict) -> StreamCorrection:
        """Each earlier frame's move: into chunk 0's frame by the Sim(3) it was answered
        with, out by the corrected one, in the world of the reference camera."""
        world = geometry.sim3_to_matrix(*loops.stack(self.current[:-1])) @ np.linalg.inv(
            geometry.sim3_to_matrix(*loops.stack(self.answered)))
        moves = geometry.matrix_to_sim3(to_reference @ world @ np.linalg.inv(to_reference))
        owner = np.repeat(np.arange(len(self.poses)), [len(p) for p in self.poses])  # each frame's chunk
        scale, rotation, translation = (np.asarray(v)[owner] for v in (moves.scale, moves.rotation,
                                                                       moves.translation))
        cam_to_world = geometry.apply_sim3_to_poses(scale, rotation, translation, np.concatenate(self.poses))
        return StreamCorrection(np.arange(len(owner)), geometry.invert_rigid(cam_to_world), scale, rotation,
                                translation, report)

    def state(self) -> dict:
        """Flat arrays (:meth:`restore`), with the chain's consecutive alignments; the
        frames and descriptors are the spool's."""
        chain = self.chain
        state = {"ranges": np.array(self.chunks), "poses": np.concatenate(self.poses),
                 "answered_frames": np.array([len(p) for p in self.poses]),
                 "pairwise_rms": np.array([r for _, r in chain.pairwise]),
                 **_sims("pairwise", [p for p, _ in chain.pairwise]),
                 **_sims("answered", self.answered), **_sims("current", self.current)}
        if self.corrections[0] is not None:
            state["corrections"] = np.concatenate(self.corrections)
        loop_sims = [loop.sim3 for loop in self.loops]
        state |= {"loop_chunks": np.array([lp.chunks for lp in self.loops], np.int64).reshape(-1, 2),
                  "loop_frames": np.array([lp.frames for lp in self.loops], np.int64).reshape(-1, 2),
                  "loop_numbers": np.array([(lp.similarity, lp.overlap, lp.rms) for lp in self.loops]).reshape(-1, 3),
                  **_sims("loop", loop_sims)}
        return state

    def restore(self, state: dict) -> None:
        """Continue after ``state`` (of :meth:`state`), the chain's consecutive alignments
        taken on from it."""
        self.chain.pairwise = list(zip(_unsims(state, "pairwise"), (float(r) for r in state["pairwise_rms"])))
        self.chunks = [tuple(int(v) for v in r) for r in state["ranges"]]
        cuts = np.cumsum([b - a for a, b in self.chunks])[:-1]
        self.descriptors = self.spool.descriptors(len(self.chunks))
        self.corrections = (np.split(np.asarray(state["corrections"]), cuts) if "corrections" in state
                            else [None] * len(self.chunks))
        self.answered, self.current = _unsims(state, "answered"), _unsims(state, "current")
        self.poses = np.split(np.asarray(state["poses"]), np.cumsum(state["answered_frames"])[:-1])
        numbers = np.asarray(state["loop_numbers"])
        self.loops = [loops.Loop(tuple(int(v) for v in c), tuple(int(v) for v in f), *(float(v) for v in x), sim)
                      for c, f, x, sim in zip(state["loop_chunks"], state["loop_frames"], numbers,
                                              _unsims(state, "loop"))]
        self.spool.reopen(int(self.chunks[-1][1]))


def _sims(name: str, sims: list[Sim3]) -> dict:
    """Sim(3)s as three flat arrays ``<name>_scale`` (K,), ``_rotation`` (K,3,3), ``_translation`` (K,3)."""
    return {f"{name}_scale": np.array([s for s, _, _ in sims], np.float64).reshape(-1),
            f"{name}_rotation": np.array([r for _, r, _ in sims], np.float64).reshape(-1, 3, 3),
            f"{name}_translation": np.array([t for _, _, t in sims], np.float64).reshape(-1, 3)}


def _unsims(state: dict, name: str) -> list[Sim3]:
    return [(float(s), np.asarray(r), np.asarray(t))
            for s, r, t in zip(state[f"{name}_scale"], state[f"{name}_rotation"], state[f"{name}_translation"])]
