"""Live video: ``d4rt.stream(source)`` reconstructs frames as they arrive, one chunk behind.

The chunks are those of a finished video (:func:`d4rt.pipeline.longvideo.plan_chunks`):
chunk k holds the L frames from k·(L − O); when the stream ends, a last chunk ends at its
last frame (starting earlier, so it holds L frames), and a stream of at most L frames is
one clip. So, for the same chunking, each answer equals ``d4rt.reconstruct`` of the
finished video: chunk k's cameras are fitted with its first frame as world and aligned by
Sim(3) to chunk k − 1 on their shared frames (:class:`~d4rt.pipeline.longvideo.ChunkChain`),
its maps and tracks moved by the chained Sim(3) into the world of the reference frame.

What is kept between chunks is bounded, however long the stream: the last L frames, the
chunk before (encoded) and its Sim(3), the live tracks' seeds. Where a finished video needs
its future, the stream says so: a shared lens (``camera_model`` with ``lens="shared"``) is
fitted on the first chunk's frames and kept for the later ones; ``loop_closure`` finds a
revisit when its second visit arrives, and corrects the past then: the step carries a
:class:`~d4rt.pipeline.stream_loops.StreamCorrection` of every earlier frame
(:mod:`d4rt.pipeline.stream_loops`; it keeps the frames on disk, a little per frame in memory).
"""

from __future__ import annotations

import ctypes
import time
import warnings
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from d4rt import geometry
from d4rt.geometry import invert_rigid
from d4rt.io.video import MIN_SIDE
from d4rt.pipeline.cameras import Cameras, with_intrinsics
from d4rt.pipeline.decoding import encode_frames, require_finite
from d4rt.pipeline.intrinsics import given_matrices
from d4rt.pipeline.longvideo import ChunkChain
from d4rt.pipeline.maps import FrameMaps, count_map_queries, decode_maps, map_grid, maps_bar, sample_colors
from d4rt.pipeline.options import Options, make_options, takes_options
from d4rt.pipeline.reconstruct import _chunking, encode, prepare_model
from d4rt.pipeline.stream_loops import FrameSpool, StreamCorrection, StreamLoops
from d4rt.pipeline.stream_tracks import ChunkView, DenseStreamTracks, PointTracks, TrackStep
from d4rt.pipeline.tracking import check_size
from d4rt.types import Reconstruction


class StreamLagWarning(UserWarning):
    """Compute fell behind a real-time source: frames were dropped (:mod:`d4rt.io.sources`)."""


@dataclass
class StreamStep:
    """The answers for the frames one chunk adds, in the world of the reference frame.

    frames (F,) the stream's frame indices answered (after ``stride``; consecutive, the
    steps together cover every frame once); ``source_frames`` (F,) their numbers in the
    source (:meth:`d4rt.io.sources.FrameSource.numbered`: they skip the frames ``stride``
    leaves out and those a real-time source dropped); ``reconstruction`` their cameras and maps (a
    :class:`~d4rt.types.Reconstruction` of F frames); ``tracks`` the given points' tracks
    alive on these frames and ``dense_tracks`` those of every pixel (:class:`TrackStep`, or
    None when not asked); ``chunk`` the chunk's index and ``chunk_frames`` its [start, stop);
    ``arrived`` (F,) when each frame arrived and ``done`` when the step was ready
    (``time.monotonic`` seconds): a frame's latency is ``done − arrived``; ``correction``
    the loop closure this chunk found (``loop_closure``): the earlier frames corrected, or None.
    """

    frames: np.ndarray
    source_frames: np.ndarray
    reconstruction: Reconstruction
    tracks: TrackStep | None
    dense_tracks: TrackStep | None
    chunk: int
    chunk_frames: tuple[int, int]
    arrived: np.ndarray
    done: float
    correction: StreamCorrection | None = None


class _Chunker:
    """Frames in, chunks out: the last L frames (with their arrival times and numbers in the
    source) and where the next regular chunk starts; ``push`` returns a chunk when the frames of one are in,
    ``close`` the last chunk (or the one clip of a short stream)."""

    def __init__(self, length: int, overlap: int):
        self.length, self.step = length, length - overlap
        self.frames: deque = deque(maxlen=length)
        self.arrived: deque = deque(maxlen=length)
        self.source: deque = deque(maxlen=length)
        self.count, self.next_start, self.emitted_stop = 0, 0, 0

    def push(self, frame: np.ndarray, arrived: float, number: int):
        self.frames.append(frame)
        self.arrived.append(arrived)
        self.source.append(number)
        self.count += 1
        if self.count == self.next_start + self.length:
            self.next_start += self.step
            return self._emit()
        return None

    def close(self):
        """The chunk ending at the last frame, if the chunks so far do not; None otherwise."""
        if self.count > self.emitted_stop:
            return self._emit()
        return None

    def state(self) -> dict:
        return {"window": np.stack(self.frames), "source": np.array(self.source), "count": self.count,
                "next_start": self.next_start, "emitted_stop": self.emitted_stop}

    def restore(self, state: dict) -> None:
        """Continue after ``state`` (of :meth:`state`); the frames count as arriving now."""
        now = time.monotonic()
        for frame, number in zip(state["window"], state["source"]):
            self.frames.append(frame)
            self.arrived.append(now)
            self.source.append(int(number))
        self.count, self.next_start = int(state["count"]), int(state["next_start"])
        self.emitted_stop = int(state["emitted_stop"])

    def _emit(self):
        start = self.count - len(self.frames)
        first = self.emitted_stop
        self.emitted_stop = self.count
        return start, first, np.stack(self.frames), np.array(self.arrived), np.array(self.source)


class Streamer:
    """The state of a stream between chunks (see the module): ``step(start, first, frames)``
    answers a chunk of frames [start, start + len(frames)) whose new frames begin at
    ``first``; ``spool``: the folder of loop closure's frames (None: a temporary one)."""

    def __init__(self, model, options: Options, video_size: tuple[int, int], points=None, dense=None,
                 tracks_per_batch: int = 2048, spool=None):
        self.model, self.options, self.video_size = model, options, video_size
        self.chain = ChunkChain(model, options)
        self.grid = map_grid(video_size, options.resolution, getattr(model.config, "image_size", None))
        self.points = None if points is None else PointTracks(points)
        self.dense = None if dense is None else DenseStreamTracks(check_size(dense, "dense"), tracks_per_batch)
        self.to_reference: np.ndarray | None = None
        self.lens: tuple | None = None  # the first chunk's (camera model, K, distortion, ok), kept if shared
        self.chunks = 0
        self.loops = None if not options.loop_closure else StreamLoops(
            model, options, self.chain, None if options.intrinsics is None else self._given_at, FrameSpool(spool))

    def step(self, start: int, first: int, frames: np.ndarray):
        """(the Reconstruction of the new frames, their TrackSteps of the given points and of
        the dense grid (None when not asked), the StreamCorrection of a loop found or None)."""
        options, stop = self.options, start + len(frames)
        new = np.arange(first, stop)
        given = self._given(start, stop)
        encoded = encode_frames(self.model, frames, autocast=options.autocast, patches=options.patches)
        cams, samples = self.chain.add(encoded, start, stop, given)
        correction = None if self.loops is None else self.loops.close(encoded, start, first, frames, cams.correction,
                                                                      self.to_reference)
        cam_to_world = geometry.apply_sim3_to_poses(*self.chain.chained, cams.cam_to_world[new - start])
        if self.to_reference is None:
            self.to_reference = invert_rigid(cam_to_world[options.reference])
        cam_to_world = self.to_reference @ cam_to_world
        cameras = self._lens(Cameras(intrinsics=cams.intrinsics[new - start], world_to_cam=invert_rigid(cam_to_world),
                                     cam_to_world=cam_to_world, ok=cams.ok[new - start] & self.chain.aligned),
                             samples.frames(new - start))
        decode_options = options.decode_options | ({} if given is None else {"correction": cams.correction})
        maps = self._maps(encoded, frames, new - start, decode_options)
        view = ChunkView(self.model, encoded, start, stop, first, self.chain.chained, self.to_reference,
                         decode_options | {"progress": False}, cameras, self.video_size)
        tracks = None if self.points is None else self.points.step(view)
        dense = None if self.dense is None else self.dense.step(view)
        if self.loops is not None:
            self.loops.record(cam_to_world)
        self.chunks += 1
        return self._record(maps, cameras, frames[new - start], given is not None), tracks, dense, correction

    def state(self) -> dict:
        """What continues the stream after the last chunk: flat arrays (:meth:`restore`)."""
        _, start, stop, correction = self.chain.previous
        scale, rotation, translation = self.chain.chained
        model, k, distortion, ok = self.lens
        state = {"chunks": self.chunks, "previous_range": np.array([start, stop]),
                 "chained_scale": scale, "chained_rotation": rotation, "chained_translation": translation,
                 "aligned": self.chain.aligned, "to_reference": self.to_reference, "lens_model": model,
                 "lens_k": k, "lens_ok": ok}
        state |= {} if distortion is None else {"lens_distortion": distortion}
        state |= {} if correction is None else {"previous_correction": correction}
        for name, part in (("points", self.points), ("dense", self.dense), ("loops", self.loops)):
            if part is not None:
                state |= {f"{name}.{key}": value for key, value in part.state().items()}
        return state

    def restore(self, state: dict, frames: np.ndarray) -> None:
        """Continue after ``state`` (of :meth:`state`): the last chunk, of ``frames`` (the
        chunker's window, which holds just its frames after a step), encoded again."""
        options = self.options
        encoded = encode_frames(self.model, frames, autocast=options.autocast, patches=options.patches)
        start, stop = (int(v) for v in state["previous_range"])
        self.chain.previous = (encoded, start, stop, state.get("previous_correction"))
        self.chain.chained = (float(state["chained_scale"]), np.asarray(state["chained_rotation"]),
                              np.asarray(state["chained_translation"]))
        self.chain.aligned, self.chain.count = bool(state["aligned"]), int(state["chunks"])
        self.chunks, self.to_reference = int(state["chunks"]), np.asarray(state["to_reference"])
        self.lens = (str(state["lens_model"]), np.asarray(state["lens_k"]), state.get("lens_distortion"),
                     bool(state["lens_ok"]))
        for name, part in (("points", self.points), ("dense", self.dense), ("loops", self.loops)):
            if part is not None:
                part.restore({key.partition(".")[2]: value for key, value in state.items()
                              if key.startswith(f"{name}.")})

    def _given(self, start: int, stop: int) -> np.ndarray | None:
        """Known intrinsics (stop−start,3,3) of frames [start, stop), or None."""
        rows = self.options.intrinsics
        if rows is None:
            return None
        if len(rows) > 1 and len(rows) < stop:
            raise ValueError(f"intrinsics gives one K per frame for {len(rows)} frames; the stream reached frame "
                             f"{stop - 1}: give one K for every frame")
        return given_matrices(rows if len(rows) == 1 else rows[start:stop], stop - start, *self.video_size)

    def _given_at(self, ids: np.ndarray) -> np.ndarray:
        """Known intrinsics (n,3,3) of the frames ``ids`` (they have arrived)."""
        rows = self.options.intrinsics
        return given_matrices(rows if len(rows) == 1 else np.asarray(rows)[ids], len(ids), *self.video_size)

    def _lens(self, cameras: Cameras, samples) -> Cameras:
        """The new frames' intrinsics of the options' camera model: a pinhole's or a lens per
        frame fitted now; a shared lens fitted on the first chunk and kept."""
        options = self.options
        if options.camera_model == "pinhole" or options.lens == "per_frame" or self.lens is None:
            fitted = with_intrinsics(cameras, samples, options.camera_model, options.lens, options.square_pixels,
                                     video_size=self.video_size)
            if self.lens is None:
                self.lens = (fitted.camera_model, fitted.intrinsics[0],
                             None if fitted.distortion is None else fitted.distortion[0], bool(fitted.ok[0]))
            return fitted
        model, k, distortion, ok = self.lens
        if model == "pinhole":  # the first chunk's lens was no lens: pinholes throughout
            return with_intrinsics(cameras, samples, "pinhole", options.lens, video_size=self.video_size)
        n = len(cameras.ok)
        return replace(cameras, intrinsics=np.repeat(k[None], n, 0), distortion=np.repeat(distortion[None], n, 0),
                       camera_model=model, ok=cameras.ok & ok)

    def _maps(self, encoded, frames, rows, decode_options) -> FrameMaps:
        options = self.options
        outputs = options.outputs if options.maps else ()
        maps = FrameMaps.allocate(len(rows), self.grid, outputs)
        if not outputs:
            return maps
        tolerance = options.map_tolerance if options.map_sampling == "adaptive" else None
        total = count_map_queries(len(rows), self.grid, outputs)
        with maps_bar(len(rows), self.grid, outputs, total, f"maps (chunk {self.chunks})", options.progress,
                      adaptive=tolerance is not None) as bar:
            decode_maps(self.model, encoded, maps, frames=rows, rows=range(len(rows)), reference=0,
                        decode_options=decode_options, num_frames=len(frames), sim3=self.chain.chained, bar=bar,
                        tolerance=tolerance, images=frames)
        if maps.points is not None:
            m = self.to_reference
            r, t = m[:3, :3].astype(np.float32), m[:3, 3].astype(np.float32)
            for row in maps.points:
                row[...] = row @ r.T + t
        return maps

    def _record(self, maps: FrameMaps, cameras: Cameras, frames: np.ndarray, given: bool) -> Reconstruction:
        require_finite("the stream's maps and cameras",
                       {**{n: getattr(maps, n) for n in maps.outputs}, "intrinsics": cameras.intrinsics,
                        "world_to_cam": cameras.world_to_cam, "distortion": cameras.distortion})
        return Reconstruction(
            depth=maps.depth, confidence=maps.confidence, normals=maps.normals, points=maps.points,
            motion=maps.motion, colors=sample_colors(frames, self.grid) if self.options.maps else None,
            intrinsics=cameras.intrinsics, world_to_cam=cameras.world_to_cam, camera_ok=cameras.ok,
            reference=self.options.reference, video_size=self.video_size, grid=self.grid,
            camera_model=cameras.camera_model, distortion=cameras.distortion,
            metadata={"intrinsics": "given" if given else "estimated",
                      **({} if self.options.precision is None else {"precision": self.options.precision}),
                      **({} if cameras.camera_model == "pinhole" else {"lens": self.options.lens}),
                      **({} if cameras.lens_rejected is None else {"lens_rejected": cameras.lens_rejected})})


@takes_options()
def stream(source, model=None, *, points=None, dense: tuple[int, int] | None = None, tracks_per_batch: int = 2048,
           follow: bool = False, timeout: float = 10.0, realtime: bool | None = None, fps: float | None = None,
           max_lag: int | None = None, resume: dict | None = None, spool=None, options: Options | None = None,
           **changes) -> Stream:
    """Reconstruct a video while it arrives: an iterator of :class:`StreamStep`, one per
    chunk, each given as soon as the chunk's frames are in (see :mod:`d4rt.pipeline.stream`).

    source: what :func:`d4rt.io.sources.open_source` opens — an iterable of (H,W,3) frames
    (uint8, or float in [0, 1]), a video file, a folder of frames, or a URL / camera device
    ffmpeg opens; ``follow``, ``timeout``, ``realtime``, ``fps`` and ``max_lag`` are its
    (frames still being written; reading a live source at its pace, dropping the oldest
    waiting frames past ``max_lag``).
    model: as for :func:`d4rt.encode`.
    points: (N,3) (t, x, y) query points (t the stream's frame, after ``stride``), tracked
    from the chunk holding t on; dense: a (h, w) grid whose every pixel is tracked (paper
    Algorithm 1, at most ``tracks_per_batch`` new tracks a round).
    ``reference`` must be a frame of the first chunk; ``max_frames`` ends the stream there.
    resume: the :meth:`Stream.state` of an earlier stream of the same source, model and
    options after one of its steps: this one reads the source from its start, skips the
    frames that stream had read and goes on from that step (its later steps are the same).
    spool: with ``loop_closure``, the folder its frames are kept in (None: a temporary one,
    removed with the stream); a resumed stream with loop closure needs its stream's spool.
    """
    from d4rt.io.sources import open_source

    options = make_options(stream, options, changes)
    if options.loop_closure and resume is not None and spool is None:
        raise ValueError("resume with loop_closure needs spool=, the folder the resumed stream kept its frames in")
    if points is not None:
        points = _check_points(points)
    frames = open_source(source, follow=follow, timeout=timeout, realtime=realtime, fps=fps, max_lag=max_lag,
                         stride=options.stride, max_frames=options.max_frames)
    return Stream(frames, model, options, points, dense, tracks_per_batch, resume, spool)


class Stream:
    """The iterator of :func:`stream`'s steps; :meth:`state` after a step is what a later
    stream of the same source and options needs to continue from there (``resume=``)."""

    def __init__(self, frames, model, options: Options, points, dense, tracks_per_batch, resume=None, spool=None):
        self.frames, self.model, self.options = frames, model, options
        self.points, self.dense, self.tracks_per_batch, self.resume = points, dense, tracks_per_batch, resume
        self.spool = spool
        self._chunker = self._streamer = None
        self.precision = None  # the precision's Choice, from the first frame on
        self._steps = self._run()

    def __iter__(self) -> Stream:
        return self

    def __next__(self) -> StreamStep:
        return next(self._steps)

    def state(self) -> dict | None:
        """Flat numpy arrays: the last L frames, the chunk before and its Sim(3), the live
        tracks, loop closure's state (its frames are the spool's) — None before the first
        step, and after the one step of a one-clip stream."""
        if self._streamer is None or self._streamer.chunks == 0:
            return None
        return {**{f"chunker.{k}": v for k, v in self._chunker.state().items()}, **self._streamer.state()}

    def _start(self, frame: np.ndarray) -> tuple[int, int]:
        """At the first frame: the video's size, then the model, the chunking and the state."""
        video_size = _check_size(frame)
        if self.points is not None:
            _check_points_inside(self.points, video_size)
        self.model, self.options, self.precision = _stream_model(self.model, self.options, video_size)
        if self.frames.realtime and self.frames.max_lag is None:
            self.frames.max_lag = self.options.chunk_length  # frames waiting past one chunk are dropped
        self._chunker = _Chunker(self.options.chunk_length, self.options.overlap)
        self._streamer = Streamer(self.model, self.options, video_size, self.points, self.dense,
                                  self.tracks_per_batch, self.spool)
        if self.resume is not None:
            self._chunker.restore({k.partition(".")[2]: v for k, v in self.resume.items()
                                   if k.startswith("chunker.")})
            self._streamer.restore({k: v for k, v in self.resume.items() if not k.startswith("chunker.")},
                                   np.asarray(self.resume["chunker.window"]))
        return video_size

    def _run(self) -> Iterator[StreamStep]:
        frames, first_chunk, video_size = self.frames, None, None
        skip = 0 if self.resume is None else int(self.resume["chunker.count"])
        for index, (number, frame) in enumerate(frames.numbered()):
            arrived = time.monotonic()
            if video_size is None:
                video_size = self._start(frame)
            if index < skip:  # read before the stream was resumed
                continue
            chunker, streamer = self._chunker, self._streamer
            if first_chunk is not None:  # a frame after the first chunk: the stream is longer than one clip
                yield _answer(streamer, first_chunk, frames)  # (before the frame is taken: its state has not)
                first_chunk = None
            ready = chunker.push(_frame(frame, video_size, index), arrived, number)
            if ready is not None and streamer.chunks == 0 and ready[0] == 0:
                first_chunk = ready  # waits for one more frame: a stream of one chunk is one clip
            elif ready is not None:
                yield _answer(streamer, ready, frames)
        if video_size is None:
            raise ValueError(f"the stream {frames.name} gave no frame")
        if skip and self._chunker.count < skip:
            raise ValueError(f"the stream {frames.name} gave {self._chunker.count} frames, fewer than the "
                             f"{skip} read before it was resumed: not the same source")
        last = first_chunk or self._chunker.close()
        if last is not None and self._streamer.chunks == 0:  # at most one clip: the finished clip's answers
            yield _one_clip(last, self.model, self.options, self.points, self.dense, self.tracks_per_batch)
        elif last is not None:
            yield _answer(self._streamer, last, frames)


def _stream_model(model, options: Options, video_size: tuple[int, int]):
    """(model, options with the precision and the chunking resolved, the precision's
    :class:`~d4rt.pipeline.precision.Choice`), the options checked against the stream's frame
    size and the model's clip first."""
    rows = options.intrinsics
    given_matrices(rows if rows is None else rows[:1], 1, *video_size)  # out of range: before the model loads
    model, choice = prepare_model(model, options.device, options.autocast, options.precision)
    length, overlap = _chunking(model.config, options.chunk_length, options.overlap)
    if options.reference >= length:
        raise ValueError(f"reference must be a frame of the stream's first chunk, in [0, {length - 1}], "
                         f"got {options.reference}")
    return model, replace(options, autocast=choice.autocast, precision=choice.precision, chunk_length=length,
                          overlap=overlap), choice


def _answer(streamer: Streamer, chunk, source) -> StreamStep:
    """The step of ``chunk``; one warning when ``source`` dropped frames meanwhile."""
    lag = source.lag_report()
    if lag:
        warnings.warn(lag, StreamLagWarning, stacklevel=3)
    start, first, frames, arrived, numbers = chunk
    k = streamer.chunks
    rec, tracks, dense, correction = streamer.step(start, first, frames)
    _return_freed_memory()
    stop = start + len(frames)
    return StreamStep(np.arange(first, stop), numbers[first - start:], rec, tracks, dense, k, (start, stop),
                      arrived[first - start:], time.monotonic(), correction)


def _return_freed_memory() -> None:
    """Give the memory a chunk freed back to the system (glibc; elsewhere nothing): glibc keeps
    freed blocks of the chunks' varying sizes, and a long stream's resident memory would creep
    up by hundreds of MB although nothing is kept (measured: benchmarks/stream.py)."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


def _glibc():
    try:
        libc = ctypes.CDLL("libc.so.6")
        return libc if hasattr(libc, "malloc_trim") else None
    except OSError:
        return None


_LIBC = _glibc()


def _one_clip(chunk, model, options, points, dense, tracks_per_batch) -> StreamStep:
    """The one step of a stream no longer than a chunk: the finished clip's answers."""
    start, _, frames, arrived, numbers = chunk
    if len(frames) < 2:
        raise ValueError(f"a stream must have at least 2 frames, got {len(frames)}")
    scene = encode(frames, model, options=replace(options, stride=1, max_frames=None))
    rec = scene.reconstruct()
    tracks = dense_tracks = None
    if points is not None:  # the points of the stream's frames (those of later frames never start)
        ids = np.flatnonzero(points[:, 0] < len(frames))
        tracks = TrackStep(ids, scene.track(points[ids])) if len(ids) else None
    if dense is not None:
        found = scene.tracker().track_all(check_size(dense, "dense"), tracks_per_batch=tracks_per_batch,
                                          world=True, progress=False)
        dense_tracks = TrackStep(np.arange(len(found.tracks.queries)), found.tracks)
    return StreamStep(np.arange(len(frames)), numbers, rec, tracks, dense_tracks, 0, (0, len(frames)), arrived,
                      time.monotonic())


def _check_points(points) -> np.ndarray:
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
        raise ValueError(f"points must be a non-empty (N, 3) array of finite (t, x, y), got shape {pts.shape}")
    if (pts[:, 0] != np.round(pts[:, 0])).any() or (pts[:, 0] < 0).any():
        raise ValueError("points t must be integer frame indices >= 0 (frames of the stream)")
    return pts


def _check_points_inside(points: np.ndarray, video_size: tuple[int, int]) -> None:
    height, width = video_size
    x, y = points[:, 1], points[:, 2]
    if (x < 0).any() or (x > width).any() or (y < 0).any() or (y > height).any():
        raise ValueError(f"points (x, y) must lie inside the frame: 0 <= x <= {width}, 0 <= y <= {height}")


def _check_size(frame: np.ndarray) -> tuple[int, int]:
    if frame.ndim != 3 or frame.shape[2] != 3 or min(frame.shape[:2]) < MIN_SIDE:
        raise ValueError(f"stream frames must be (H, W, 3) RGB, at least {MIN_SIDE} pixels a side, "
                         f"got {frame.shape}")
    return int(frame.shape[0]), int(frame.shape[1])


def _frame(frame: np.ndarray, video_size: tuple[int, int], index: int) -> np.ndarray:
    if frame.shape[:2] != video_size:
        raise ValueError(f"stream frame {index} is {frame.shape[0]}x{frame.shape[1]}, the stream's frames are "
                         f"{video_size[0]}x{video_size[1]}")
    return frame
