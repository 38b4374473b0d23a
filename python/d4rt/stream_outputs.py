"""The folder ``d4rt stream SOURCE -o OUT`` writes chunk by chunk, and reading it back.

Each step of :func:`d4rt.stream` adds, every file written atomically and recorded as d4rt's
(:mod:`d4rt.atomic`): ``chunks/chunk_NNNNN.npz`` (the step's cameras and maps, a
:class:`~d4rt.types.Reconstruction` of its frames, ``metadata["frames"]`` their first and
stop), ``points/points_NNNNN.ply`` (its confident world points), ``depth/depth_NNNNNN.png``
per frame, ``tracks/tracks_NNNNN.npz`` and ``dense/dense_NNNNN.npz`` (the tracks on its
frames, with their ids) when asked; with ``--loop-closure``, ``frames/frames_NNNNNN.npy``
and ``frames/descriptors_NNNNN.npy`` (the step's new frames and its chunk's frame descriptors,
which later loops are found and verified on; removed when the stream ends) and,
when the step closed a loop, ``corrections/correction_NNNNN.npz`` (the
:class:`~d4rt.pipeline.stream_loops.StreamCorrection` of every earlier frame); then
``trajectory.txt`` (every frame so far, TUM ``frame tx ty tz qx qy qz qw``, camera to world,
earlier frames as the last correction put them), ``state.npz`` (what continues the stream:
:meth:`d4rt.pipeline.stream.Stream.state`) and last ``stream.json`` (what it was made from,
the chunks and frames complete, the chunk of the last correction, ``complete`` once the
stream ended). The per-chunk files stay as their step gave them: :func:`read_stream`
applies the last correction. A killed stream leaves
a readable folder up to its last complete chunk (:func:`read_stream` reads what
``stream.json`` lists), and a re-run of the same source and options goes on from there
(the source read again from its start, the frames done skipped); a stream of a live source
(a URL, a device) cannot be read again: its unfinished folder is refused, never replaced.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from d4rt.atomic import atomic_path, check_writable, clear, discard, recorded_in
from d4rt.geometry import invert_rigid
from d4rt.io.export import confident_points, load_reconstruction, save_reconstruction, write_ply
from d4rt.pipeline.stream_loops import StreamCorrection
from d4rt.transforms import matrix_to_quaternion
from d4rt.types import Reconstruction, Tracks
from d4rt.viz import colorize, write_png

INDEX, STATE, SPOOL = "stream.json", "state.npz", "frames"
#: every file a stream folder holds (globs), the index last
STREAM_FILES = ("chunks/chunk_*.npz", "points/points_*.ply", "depth/depth_*.png", "tracks/tracks_*.npz",
                "dense/dense_*.npz", f"{SPOOL}/*.npy", "corrections/correction_*.npz", "trajectory.txt",
                STATE, INDEX)


class AlreadyComplete(Exception):
    """The folder holds the complete stream of the same source and options."""


class StreamWriter:
    """Writes the steps of a stream into ``out`` (see the module); ``record``: what the
    stream is made from (source, options, ``live``: a source that cannot be read again),
    kept in ``stream.json``. ``resume``: the state to go on from (None: a new stream, the
    folder's older stream removed); AlreadyComplete when the folder holds this stream whole."""

    def __init__(self, out: str | Path, record: dict):
        self.out, self.record = Path(out), json.loads(json.dumps(record))  # as stream.json gives it back
        for pattern in STREAM_FILES:  # a file of the user's in the way: refused before any work
            for path in sorted(self.out.glob(pattern)):
                check_writable(path)
        self.chunks, self.frames, self.poses = 0, 0, []
        self.depth_range: tuple[float, float] | None = None
        self.correction: int | None = None  # the chunk of the last correction
        self.resume = self._earlier()
        if self.resume is None:
            clear(self.out)

    def _earlier(self) -> dict | None:
        """The state of the folder's unfinished stream of this source and options (its counts
        and trajectory taken on), or None; refuses an unfinished stream of a live source."""
        if not (self.out / INDEX).is_file():
            return None
        index = read_index(self.out)
        same = all(index.get(k) == self.record.get(k) for k in ("source", "options"))
        if same and index.get("complete"):
            raise AlreadyComplete(f"{self.out} already holds the complete stream of {self.record['source']} with "
                                  "these options (choose another folder for a new one)")
        if index.get("live") and not index.get("complete"):
            raise ValueError(f"{self.out} holds an unfinished stream of the live source {index.get('source')}, "
                             "which cannot be read again to go on: choose another output folder (or move that one)")
        if not same or not (self.out / STATE).is_file():
            return None
        state = _read_state(self.out / STATE)
        self.chunks, self.frames = int(state["chunks"]), int(state["chunker.emitted_stop"])
        self.depth_range = None if "depth_range" not in index else tuple(index["depth_range"])
        self.correction = index.get("correction")
        lines = (self.out / "trajectory.txt").read_text().splitlines(keepends=True)[1:]
        self.poses = lines[:self.frames]
        return state

    def write(self, step, state: dict | None = None) -> None:
        """Write one :class:`~d4rt.pipeline.stream.StreamStep`, and the ``state`` to go on
        from it (:meth:`~d4rt.pipeline.stream.Stream.state`); ``stream.json`` last."""
        out, k, rec = self.out, step.chunk, step.reconstruction
        first = int(step.frames[0])
        with recorded_in(out):
            rec = replace(rec, metadata=rec.metadata | {"frames": [first, int(step.frames[-1]) + 1],
                                                        "source_frames": step.source_frames.tolist()})
            save_reconstruction(rec, out / "chunks" / f"chunk_{k:05d}.npz")
            if rec.points is not None and rec.confidence is not None:
                write_ply(out / "points" / f"points_{k:05d}.ply", *confident_points(rec))
            if rec.depth is not None:
                self._depth_images(rec.depth, first)
            for name, found in (("tracks", step.tracks), ("dense", step.dense_tracks)):
                if found is not None:
                    _save_tracks(out / name / f"{name}_{k:05d}.npz", found.ids, found.tracks)
            if step.correction is not None:
                _save_correction(out / "corrections" / f"correction_{k:05d}.npz", step.correction)
                self.poses[:first] = _tum_lines(invert_rigid(step.correction.world_to_cam), 0)
                self.correction = k
            self.poses.extend(_tum_lines(rec.cam_to_world, first))
            with atomic_path(out / "trajectory.txt") as tmp:
                tmp.write_text("# frame tx ty tz qx qy qz qw (camera to world)\n" + "".join(self.poses))
            if state is not None:
                with atomic_path(out / STATE) as tmp:
                    with open(tmp, "wb") as f:
                        np.savez(f, **state)
            self.chunks, self.frames = k + 1, first + len(step.frames)
            self._index(complete=False)

    def finish(self) -> None:
        """Mark the stream complete (it ended), then remove the frames loop closure kept."""
        with recorded_in(self.out):
            self._index(complete=True)
        for path in sorted((self.out / SPOOL).glob("*.npy")):
            discard(path)

    def _depth_images(self, depth: np.ndarray, first: int) -> None:
        if self.depth_range is None:  # one colour range for the whole stream, the first chunk's
            finite = depth[np.isfinite(depth)]
            lo, hi = (np.percentile(finite, [2, 98]) if finite.size else (0.0, 1.0))
            self.depth_range = float(lo), float(max(hi, lo + 1e-6))
        lo, hi = self.depth_range
        for t, frame in enumerate(depth):
            write_png(self.out / "depth" / f"depth_{first + t:06d}.png", colorize(frame, lo, hi),
                      {"depth_near": f"{lo:.6g}", "depth_far": f"{hi:.6g}"})

    def _index(self, complete: bool) -> None:
        with atomic_path(self.out / INDEX) as tmp:
            tmp.write_text(json.dumps({**self.record, "chunks": self.chunks, "frames": self.frames,
                                       "complete": complete, "depth_range": self.depth_range,
                                       "correction": self.correction}, indent=1))


#: what every state.npz holds (Stream.state): without them a stream cannot go on
STATE_KEYS = ("chunks", "chunker.count", "chunker.emitted_stop", "chunker.window", "previous_range",
              "chained_scale", "to_reference")


def _read_state(path: Path) -> dict:
    """The arrays of a stream folder's ``state.npz``; ValueError naming it when it cannot be
    read or lacks what a stream goes on from (it is written atomically: damaged by another hand)."""
    try:
        with np.load(path) as saved:
            state = dict(saved)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path} cannot be read ({error}): the stream cannot go on from it; remove the folder "
                         "to start again, or choose another output folder") from None
    missing = [k for k in STATE_KEYS if k not in state]
    if missing:
        raise ValueError(f"{path} lacks {', '.join(missing)}: it is no state a d4rt stream wrote; remove the "
                         "folder to start again, or choose another output folder")
    return state


def _tum_lines(cam_to_world: np.ndarray, first: int) -> list[str]:
    lines = []
    for t, pose in enumerate(cam_to_world):
        w, x, y, z = matrix_to_quaternion(pose[:3, :3])
        lines.append(f"{first + t} {' '.join(f'{v:.9g}' for v in (*pose[:3, 3], x, y, z, w))}\n")
    return lines


def _save_correction(path: Path, correction: StreamCorrection) -> None:
    arrays = {k: v for k, v in correction.__dict__.items() if k != "report"}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays, report=json.dumps(correction.report))


def read_correction(path: str | Path) -> StreamCorrection:
    """The :class:`~d4rt.pipeline.stream_loops.StreamCorrection` of a ``correction_*.npz``."""
    with np.load(path) as saved:
        arrays = {k: saved[k] for k in saved.files if k != "report"}
        return StreamCorrection(**arrays, report=json.loads(str(saved["report"])))


def _save_tracks(path: Path, ids: np.ndarray, tracks: Tracks) -> None:
    arrays = {"ids": ids, **{k: v for k, v in tracks.__dict__.items() if v is not None}}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def read_index(out: str | Path) -> dict:
    """The ``stream.json`` of a stream folder (FileNotFoundError naming it when there is none)."""
    path = Path(out) / INDEX
    if not path.is_file():
        raise FileNotFoundError(f"{out} is not a d4rt stream folder (no {INDEX}); make one with: "
                                f"d4rt stream SOURCE -o {out}")
    return json.loads(path.read_text())


def read_stream(out: str | Path, corrected: bool = True) -> tuple[Reconstruction, dict[str, tuple[np.ndarray, Tracks]]]:
    """(the Reconstruction of every frame written so far, {"tracks" / "dense": (ids, Tracks)
    over those frames, NaN / 0 where a track was not alive}) of a stream folder; with
    ``corrected``, the last loop closure's correction applied (cameras, depth, points,
    tracks), else each chunk as its step gave it."""
    out = Path(out)
    index = read_index(out)
    chunks = [load_reconstruction(out / "chunks" / f"chunk_{k:05d}.npz") for k in range(index["chunks"])]
    if not chunks:
        raise ValueError(f"the stream folder {out} holds no complete chunk yet")
    names = [n for n in ("depth", "confidence", "normals", "points", "colors", "motion", "intrinsics",
                         "world_to_cam", "camera_ok", "distortion") if getattr(chunks[0], n) is not None]
    rec = replace(chunks[0], **{n: np.concatenate([getattr(c, n) for c in chunks]) for n in names},
                  metadata={k: v for k, v in chunks[0].metadata.items() if k not in ("frames", "source_frames")}
                  | {"source_frames": [n for c in chunks for n in c.metadata["source_frames"]]})
    frames = sum(len(c.world_to_cam) for c in chunks)
    tracks = {}
    for name in ("tracks", "dense"):
        files = [out / name / f"{name}_{k:05d}.npz" for k in range(len(chunks))]
        if all(f.is_file() for f in files):
            tracks[name] = _joined([np.load(f) for f in files], [c.metadata["frames"][0] for c in chunks], frames)
    if corrected and index.get("correction") is not None:
        correction = read_correction(out / "corrections" / f"correction_{index['correction']:05d}.npz")
        rec = correction.corrected(rec)
        tracks = {name: (ids, correction.corrected_tracks(found)) for name, (ids, found) in tracks.items()}
    return rec, tracks


def _joined(parts, firsts, frames: int) -> tuple[np.ndarray, Tracks]:
    """(ids, Tracks over every frame) of the per-chunk track files ``parts``."""
    ids = np.unique(np.concatenate([p["ids"] for p in parts]))
    row = {i: r for r, i in enumerate(ids)}
    queries = np.zeros((len(ids), 3))
    full = {"points_cam": np.full((len(ids), frames, 3), np.nan, np.float32),
            "points_world": np.full((len(ids), frames, 3), np.nan, np.float32),
            "uv_px": np.full((len(ids), frames, 2), np.nan, np.float32),
            "visibility": np.zeros((len(ids), frames), np.float32),
            "confidence": np.zeros((len(ids), frames), np.float32)}
    for part, first in zip(parts, firsts):
        rows = np.array([row[i] for i in part["ids"]], np.int64)
        queries[rows] = part["queries"]
        n = part["visibility"].shape[1]
        for name, array in full.items():
            array[rows, first:first + n] = part[name]
    return ids, Tracks(queries=queries, **full)
