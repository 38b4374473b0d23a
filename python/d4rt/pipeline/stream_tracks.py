"""Tracks of a stream (:mod:`d4rt.pipeline.stream`), continued chunk by chunk with only the
chunk before kept: the long-video forward sweep of :class:`d4rt.pipeline.longvideo.ChunkedTracker`.

A track starts in its home chunk (the first holding its query frame) and is handed to the
next chunk at its most visible position in their shared frames; one not visible in any
shared frame ends there. Each chunk reports the tracks alive in it on the frames it answers
for (its new frames): a track is never reported on frames before its home chunk's new ones,
which the stream has already given (the finished video's tracker extends them backwards).
Dense tracks (paper Algorithm 1) seed the chunk's new frames' grid pixels that no
continued track covers, earliest frame first, as the finished video's sweep does.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from d4rt import geometry
from d4rt.pipeline.tracking import SceneTracker, _to_tracks, through_queries
from d4rt.types import Tracks

#: a handed-on track must be at least this visible in a shared frame (as ChunkedTracker)
VISIBILITY_THRESHOLD = 0.5


@dataclass
class TrackStep:
    """Tracks on a step's frames: ``ids`` (n,) of the tracks (indices of the given points,
    or the dense tracks' numbers in start order) and their ``tracks`` (a :class:`Tracks`
    over the step's F frames; ``queries`` (n,3) are (t, x, y) with t the stream's frame)."""

    ids: np.ndarray
    tracks: Tracks


@dataclass
class ChunkView:
    """What the tracks of one chunk need: its ``encoded`` frames [start, stop), the frames
    it answers for [first, stop), its Sim(3) into chunk 0's frame ``chained``, the world
    move ``to_reference`` (4,4), its decode options, the ``cameras`` of its new frames and
    the (H, W) of the video."""

    model: object
    encoded: object
    start: int
    stop: int
    first: int
    chained: tuple[float, np.ndarray, np.ndarray]
    to_reference: np.ndarray
    decode_options: dict
    cameras: object
    video_size: tuple[int, int]


class LiveTracks:
    """The tracks alive after the last chunk: seeds (normalised uv, stream frame), ids and
    query points, and their decoded (uv, visibility) in that chunk for the hand-off."""

    def __init__(self):
        self.ids = np.zeros(0, np.int64)
        self.queries = np.zeros((0, 3))
        self.uv = torch.zeros(0, 2)
        self.t = torch.zeros(0, dtype=torch.int64)
        self._last = None  # (start, stop, uv (n,L,2), visibility (n,L)) of the chunk before

    def __len__(self) -> int:
        return len(self.ids)

    def hand_on(self, start: int) -> None:
        """Move each track to its most visible position in the frames the last chunk shares
        with a chunk starting at ``start``; those visible in none end."""
        if self._last is None or len(self) == 0:
            return
        a, b, uv, visibility = self._last
        lo = start - a
        shared_uv, shared_vis = uv[:, lo:b - a], visibility[:, lo:b - a]
        score = np.where(((shared_uv >= 0) & (shared_uv <= 1)).all(-1), shared_vis, -1.0)
        best = score.argmax(axis=1)
        rows = np.arange(len(self))
        keep = score[rows, best] > VISIBILITY_THRESHOLD
        self.uv = torch.from_numpy(shared_uv[rows, best])[keep]
        self.t = torch.from_numpy(start + best)[keep]
        self.ids, self.queries = self.ids[keep], self.queries[keep]
        self._last = None

    def add(self, ids: np.ndarray, queries: np.ndarray, height: int, width: int) -> None:
        """Start tracks ``ids`` at query points (n,3) (t, x, y) of the chunk's new frames."""
        uv = torch.from_numpy(np.stack([queries[:, 1] / width, queries[:, 2] / height], -1)).float()
        self.ids = np.concatenate([self.ids, ids])
        self.queries = np.concatenate([self.queries, queries])
        self.uv = torch.cat([self.uv, uv])
        self.t = torch.cat([self.t, torch.from_numpy(queries[:, 0].astype(np.int64))])

    def decode(self, view: ChunkView, rows: np.ndarray | None = None) -> tuple[TrackStep, tuple]:
        """The tracks ``rows`` (default: all) decoded in ``view``'s chunk, on its new frames,
        in global units (the chunk's Sim(3), then the world), a track starting in this
        chunk through its query point (:func:`through_queries`); and the decoded (uv (n,F,2)
        normalised, visibility (n,F)) of those frames, as decoded."""
        rows = np.arange(len(self)) if rows is None else rows
        a, b, first = view.start, view.stop, view.first
        if len(rows) == 0:  # no track alive
            frames = b - first
            empty = Tracks(np.zeros((0, 3)), np.zeros((0, frames, 3), np.float32), np.zeros((0, frames, 3), np.float32),
                           np.zeros((0, frames, 2), np.float32), np.zeros((0, frames), np.float32),
                           np.zeros((0, frames), np.float32))
            return TrackStep(np.zeros(0, np.int64), empty), (empty.uv_px, empty.visibility)
        tracker = SceneTracker(view.model, view.encoded, reference=0, decode_options=view.decode_options,
                               num_frames=b - a)
        raw = tracker.decode_tracks(self.uv[rows], self.t[rows] - a, world=True, progress=False)
        self._keep_for_hand_on(rows, a, b, raw)
        s, r, t = view.chained
        new = slice(first - a, b - a)
        world = geometry.apply_sim3(s, r, t, raw["points_world"][:, new])
        m = view.to_reference
        height, width = view.video_size
        queries = self.queries[rows]
        tracks = _to_tracks(queries, {"points_cam": s * raw["points_cam"][:, new], "uv": raw["uv"][:, new],
                                      "visibility": raw["visibility"][:, new],
                                      "confidence": raw["confidence"][:, new],
                                      "points_world": (world @ m[:3, :3].T + m[:3, 3]).astype(np.float32)},
                            height, width)
        starting = queries[:, 0] >= first
        if starting.any():
            tracks = _through_own_queries(tracks, starting, first, view.cameras)
        return TrackStep(self.ids[rows], tracks), (raw["uv"][:, new], raw["visibility"][:, new])

    def _keep_for_hand_on(self, rows, a, b, raw) -> None:
        """Keep chunk [a, b)'s decoded uv and visibility of tracks ``rows`` (a track not
        decoded there has visibility −1: it is not handed on)."""
        n, length = len(self), b - a
        if self._last is None or self._last[:2] != (a, b):
            self._last = (a, b, np.zeros((0, length, 2), np.float32), np.zeros((0, length), np.float32))
        uv, visibility = self._last[2:]
        grow = n - len(uv)
        uv = np.concatenate([uv, np.zeros((grow, length, 2), np.float32)])
        visibility = np.concatenate([visibility, np.full((grow, length), -1.0, np.float32)])
        uv[rows], visibility[rows] = raw["uv"], raw["visibility"]
        self._last = (a, b, uv, visibility)

    def state(self) -> dict:
        """The arrays a resumed stream restores with :meth:`restore`."""
        last = {} if self._last is None else {"last_range": np.array(self._last[:2]), "last_uv": self._last[2],
                                               "last_visibility": self._last[3]}
        return {"ids": self.ids, "queries": self.queries, "uv": self.uv.numpy(), "t": self.t.numpy(), **last}

    @classmethod
    def restore(cls, state: dict) -> LiveTracks:
        live = cls()
        live.ids, live.queries = np.asarray(state["ids"], np.int64), np.asarray(state["queries"], np.float64)
        live.uv, live.t = torch.from_numpy(np.asarray(state["uv"], np.float32)), torch.from_numpy(
            np.asarray(state["t"], np.int64))
        if "last_range" in state:
            a, b = (int(v) for v in state["last_range"])
            live._last = (a, b, np.asarray(state["last_uv"]), np.asarray(state["last_visibility"]))
        return live


def _through_own_queries(tracks: Tracks, rows: np.ndarray, first: int, cameras) -> Tracks:
    """``tracks`` (over frames first, first+1, …) with the tracks ``rows`` (bool) put through
    their query points (their query frames are among these frames)."""
    part = Tracks(*(None if v is None else v[rows] for v in (tracks.queries, tracks.points_cam,
                                                              tracks.points_world, tracks.uv_px,
                                                              tracks.visibility, tracks.confidence)))
    local = replace(part, queries=part.queries - np.array([first, 0, 0]))
    moved = through_queries(local, cameras)
    out = replace(tracks, points_cam=tracks.points_cam.copy(), points_world=tracks.points_world.copy(),
                  uv_px=tracks.uv_px.copy(), visibility=tracks.visibility.copy())
    for name in ("points_cam", "points_world", "uv_px", "visibility"):
        getattr(out, name)[rows] = getattr(moved, name)
    return out


class _StartedTracks:
    """Tracks started one after another: the live ones and how many have started; their
    state for a resumed stream."""

    def __init__(self):
        self.live = LiveTracks()
        self.started = 0

    def state(self) -> dict:
        return {"started": self.started, **self.live.state()}

    def restore(self, state: dict) -> None:
        self.started, self.live = int(state["started"]), LiveTracks.restore(state)


class PointTracks(_StartedTracks):
    """Tracks of given query points (N,3) (t, x, y), each started when its frame arrives
    (``started``: the points, sorted by frame, before it have started)."""

    def __init__(self, points_txy: np.ndarray):
        super().__init__()
        self.points = np.asarray(points_txy, np.float64)
        self._order = np.argsort(self.points[:, 0], kind="stable")

    def step(self, view: ChunkView) -> TrackStep:
        self.live.hand_on(view.start)
        order, t = self._order, self.points[self._order, 0]
        stop = int(np.searchsorted(t, view.stop, side="left"))
        ids = order[self.started:stop]
        self.started = stop
        height, width = view.video_size
        self.live.add(ids, self.points[ids], height, width)
        return self.live.decode(view)[0]


class DenseStreamTracks(_StartedTracks):
    """Paper Algorithm 1 on a (h, w) grid of every frame, chunk by chunk: the continued tracks
    mark the grid pixels of the chunk's new frames they pass through while visible; rounds of
    at most ``tracks_per_batch`` new tracks then seed the earliest pixels left."""

    def __init__(self, grid: tuple[int, int], tracks_per_batch: int = 2048,
                 visibility_threshold: float = VISIBILITY_THRESHOLD):
        super().__init__()
        self.grid, self.tracks_per_batch, self.visibility_threshold = grid, tracks_per_batch, visibility_threshold

    def step(self, view: ChunkView) -> TrackStep:
        self.live.hand_on(view.start)
        h, w = self.grid
        frames = view.stop - view.first
        occupancy = geometry.OccupancyGrid(frames, h, w)
        parts = []
        if len(self.live):
            part, decoded = self.live.decode(view)
            self._mark(occupancy, *decoded)
            parts.append(part)
        height, width = view.video_size
        while occupancy.remaining() > 0:
            seeds = np.asarray(occupancy.sample_earliest(self.tracks_per_batch))
            queries = np.stack([view.first + seeds[:, 0], (seeds[:, 2] + 0.5) * width / w,
                                (seeds[:, 1] + 0.5) * height / h], -1).astype(np.float64)
            ids = np.arange(self.started, self.started + len(seeds))
            self.started += len(seeds)
            rows = np.arange(len(self.live), len(self.live) + len(seeds))
            self.live.add(ids, queries, height, width)
            part, decoded = self.live.decode(view, rows)
            occupancy.mark(seeds)
            self._mark(occupancy, *decoded)
            parts.append(part)
        return TrackStep(np.concatenate([p.ids for p in parts]),
                         Tracks(*(np.concatenate([getattr(p.tracks, f) for p in parts])
                                  for f in Tracks.__dataclass_fields__)))

    def _mark(self, occupancy, uv: np.ndarray, visibility: np.ndarray) -> None:
        """Mark the pixels decoded tracks (uv (n,F,2) normalised, visibility (n,F)) pass
        through while visible and inside the frame (as :func:`track_all_pixels`)."""
        visible = (visibility > self.visibility_threshold) & ((uv >= 0) & (uv < 1)).all(-1)
        occupancy.mark_visible(np.where(visible[..., None], uv, 0.0), visible)
