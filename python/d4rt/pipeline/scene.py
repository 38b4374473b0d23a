"""A video encoded once, answering every question by decoding independent queries (the
paper's central idea): raw queries, cameras, dense maps, tracks of given points and of
every pixel. Made by :func:`d4rt.encode`.

Videos longer than the model's clip are cut into overlapping chunks (paper appendix B).
Each chunk is encoded on first use and kept while the encoded chunks fit the memory
budget (the least recently used is dropped beyond it and encoded again if asked for
again), so within the budget every chunk is encoded exactly once however many questions
are asked. Answers that would cost a decode to give again (cameras, the chunk alignment)
are computed once and kept.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import replace

import numpy as np
import torch

from d4rt.pipeline import longvideo
from d4rt.pipeline.cameras import Cameras, estimate_cameras
from d4rt.pipeline.decoding import decode, encode_frames, require_finite
from d4rt.pipeline.intrinsics import given_matrices
from d4rt.pipeline.maps import (
    FrameMaps,
    count_map_queries,
    decode_maps,
    map_grid,
    maps_bar,
    sample_colors,
)
from d4rt.pipeline.options import Options
from d4rt.pipeline.precision import Choice
from d4rt.pipeline.tracking import SceneTracker, Tracker
from d4rt.types import DenseTracks, Prediction, Queries, Reconstruction, Tracks


class Scene:
    """The encoded video (T,H,W,3) ``frames``: ask it anything, each answer decoded from it.

    Made by :func:`d4rt.encode` with its :class:`~d4rt.pipeline.options.Options`
    ``options`` (precision, autocast and the chunking resolved), ``precision`` (the
    :class:`~d4rt.pipeline.precision.Choice` behind them) and ``chunks`` ([start, stop) frame
    ranges). ``encodes`` counts the chunk encodings so far, ``map_queries`` the queries the
    last maps decoded; ``given_intrinsics`` (T,3,3)
    are the options' known intrinsics of every frame (None: estimated).
    """

    def __init__(self, frames: np.ndarray, model, options: Options, chunks: list[tuple[int, int]],
                 precision: Choice | None = None):
        self.frames, self.model, self.options, self.chunks = frames, model, options, chunks
        self.precision = precision
        self.given_intrinsics = given_matrices(options.intrinsics, *frames.shape[:3])
        self.encodes = self.map_queries = 0
        self._encoded: OrderedDict[int, object] = OrderedDict()
        self._cameras: Cameras | None = None
        self._alignment: longvideo.Alignment | None = None

    @property
    def reference(self) -> int:
        """The frame whose camera is the world."""
        return self.options.reference

    @property
    def num_frames(self) -> int:
        return self.frames.shape[0]

    @property
    def video_size(self) -> tuple[int, int]:
        """(H, W) of the original video."""
        return self.frames.shape[1], self.frames.shape[2]

    def chunk(self, k: int):
        """Chunk k encoded by the model (encoded now unless kept)."""
        if k in self._encoded:
            self._encoded.move_to_end(k)
            return self._encoded[k]
        a, b = self.chunks[k]
        encoded = encode_frames(self.model, self.frames[a:b], autocast=self.options.autocast,
                                patches=self.options.patches)
        self.encodes += 1
        self._encoded[k] = encoded
        while len(self._encoded) > 1 and sum(map(_nbytes, self._encoded.values())) > self.options.memory_budget:
            self._encoded.popitem(last=False)
        return encoded

    # ---- questions ---------------------------------------------------------------------
    def query(self, queries: Queries) -> Prediction:
        """Decode raw queries (M,) — (u, v) in [0, 1] over the original frame, frame indices
        t_src, t_tgt, t_cam of the video — into a float32 CPU Prediction. A long video's
        queries must each fall within one chunk (its frames all in it); their points are
        returned in the video's scale (the chunk's Sim(3) scale applied). With known
        intrinsics the points are moved onto them (the cameras are fitted first)."""
        if queries.t_src.dim() != 1 or len(queries) == 0:
            raise ValueError(f"queries must be flat and non-empty (M,), got shape {tuple(queries.shape)}")
        frames = torch.stack([queries.t_src, queries.t_tgt, queries.t_cam])
        if frames.min() < 0 or frames.max() >= self.num_frames:
            raise ValueError(f"query frame indices must lie in [0, {self.num_frames - 1}]")
        if len(self.chunks) == 1:
            return decode(self.model, self.chunk(0), queries, **self.decode_options(0, progress=False))
        lo, hi = frames.min(0).values.numpy(), frames.max(0).values.numpy()
        starts, stops = np.array(self.chunks).T
        inside = (starts[:, None] <= lo) & (hi < stops[:, None])  # (K, M)
        if not inside.any(0).all():
            raise ValueError("each query's t_src, t_tgt and t_cam must lie in one chunk of the video "
                             f"(chunks {self.chunks})")
        home = inside.argmax(0)
        scales = [s for s, _, _ in self.alignment().chained]
        parts, order = [], []
        for k in np.unique(home):
            idx = torch.from_numpy(np.flatnonzero(home == k))
            local = queries[idx]
            a = self.chunks[k][0]
            local = Queries(local.uv, local.t_src - a, local.t_tgt - a, local.t_cam - a)
            pred = decode(self.model, self.chunk(int(k)), local, **self.decode_options(int(k), progress=False))
            parts.append(replace(pred, points=pred.points * scales[k], displacement=pred.displacement * scales[k]))
            order.append(idx)
        inverse = torch.argsort(torch.cat(order))
        return Prediction.cat(parts)[inverse]

    def cameras(self) -> Cameras:
        """Intrinsics and poses of every frame, world = camera ``reference`` (paper §2.1;
        long videos: per chunk, chained by the chunk alignment). Computed once."""
        if self._cameras is None:
            if len(self.chunks) == 1:
                self._cameras = estimate_cameras(self.model, self.chunk(0), reference=self.reference,
                                                 num_frames=self.num_frames, intrinsics=self.given_intrinsics,
                                                 **self.options.camera_options)
            else:
                self._cameras = self.alignment().cameras
        return self._cameras

    def decode_options(self, k: int, **changes) -> dict:
        """The keywords chunk k is decoded with (:func:`d4rt.pipeline.decoding.decode`):
        the options' batch size, autocast and progress (``changes`` replace them) and, with
        known intrinsics, the chunk's correction onto them (the cameras are fitted first)."""
        options = self.options.decode_options | changes
        if self.given_intrinsics is None:
            return options
        if len(self.chunks) == 1:
            return options | {"correction": self.cameras().correction}
        return options | {"correction": self.alignment().corrections[k]}

    def alignment(self) -> longvideo.Alignment:
        """A long video's chunk alignment (each chunk's Sim(3) into the world); computed once."""
        if self._alignment is None:
            self._alignment = longvideo.align(self)
        return self._alignment

    def maps(self, outputs=None, resolution=None, map_sampling=None, map_tolerance=None) -> FrameMaps:
        """Maps ``outputs`` of every frame on the grid ``resolution``, points in the world,
        every pixel decoded or coarse-to-fine (``map_sampling``, within ``map_tolerance``:
        :mod:`d4rt.pipeline.adaptive`); None: the scene's
        (:class:`~d4rt.pipeline.options.Options`)."""
        options = self._asked(outputs=outputs, resolution=resolution, map_sampling=map_sampling,
                              map_tolerance=map_tolerance)
        grid = self.grid(options.resolution)
        arrays = FrameMaps.allocate(self.num_frames, grid, options.outputs)
        total = count_map_queries(self.num_frames, grid, options.outputs)
        tolerance = options.map_tolerance if options.map_sampling == "adaptive" else None
        single = len(self.chunks) == 1
        if not single:
            self.alignment()  # the chunk Sim(3)s, before the maps' bar starts
        desc = "maps" if single else f"maps ({len(self.chunks)} chunks)"
        with maps_bar(self.num_frames, grid, options.outputs, total, desc, options.progress,
                      adaptive=tolerance is not None) as bar:
            if single:
                decode_maps(self.model, self.chunk(0), arrays, frames=range(self.num_frames),
                            rows=range(self.num_frames), reference=self.reference,
                            decode_options=self.decode_options(0), num_frames=self.num_frames, bar=bar,
                            tolerance=tolerance, images=self.frames)
            else:
                longvideo.decode_chunked_maps(self, arrays, bar, tolerance)
        self.map_queries = bar.done
        return arrays

    def grid(self, resolution=None) -> tuple[int, int]:
        """(h, w) of the maps for ``resolution`` (None: the scene's; "original"; or (h, w),
        at most the video's size)."""
        resolution = self._asked(resolution=resolution).resolution
        return map_grid(self.video_size, resolution, getattr(self.model.config, "image_size", None))

    def reconstruct(self, outputs=None, resolution=None, maps: bool | None = None, map_sampling=None,
                    map_tolerance=None) -> Reconstruction:
        """Cameras and the ``outputs`` maps on the grid ``resolution`` (``maps=False``:
        cameras only; ``map_sampling``, ``map_tolerance``: as for :meth:`maps`) as one
        Reconstruction, a plain record; None: the scene's options.
        ValueError when any of its values is NaN or ±inf (no map or camera of a
        Reconstruction uses them as a mask: :func:`~d4rt.pipeline.decoding.require_finite`)."""
        options = self._asked(outputs=outputs, resolution=resolution, maps=maps, map_sampling=map_sampling,
                              map_tolerance=map_tolerance)
        grid = self.grid(options.resolution)  # checked before any decoding
        cams = self.cameras()
        arrays = (self.maps(options.outputs, grid, options.map_sampling, options.map_tolerance) if options.maps
                  else FrameMaps())
        require_finite("the reconstruction's maps and cameras",
                       {**{n: getattr(arrays, n) for n in arrays.outputs}, "intrinsics": cams.intrinsics,
                        "world_to_cam": cams.world_to_cam, "distortion": cams.distortion})
        return Reconstruction(
            depth=arrays.depth, confidence=arrays.confidence, normals=arrays.normals, points=arrays.points,
            motion=arrays.motion,
            colors=sample_colors(self.frames, grid) if options.maps else None,
            intrinsics=cams.intrinsics, world_to_cam=cams.world_to_cam, camera_ok=cams.ok,
            reference=self.reference, video_size=self.video_size, grid=grid,
            camera_model=cams.camera_model, distortion=cams.distortion,
            metadata={"intrinsics": "estimated" if self.given_intrinsics is None else "given",
                      **({} if self.options.precision is None else {"precision": self.options.precision}),
                      **({} if cams.camera_model == "pinhole" else {"lens": self.options.lens}),
                      **({} if cams.lens_rejected is None else {"lens_rejected": cams.lens_rejected}),
                      **self._alignment_report()},
        )

    def _alignment_report(self) -> dict:
        """``{"loop_closure": report}`` when loop closure was asked for, else {}."""
        if not self.options.loop_closure:
            return {}
        if len(self.chunks) == 1:
            return {"loop_closure": {"loops": [], "candidates": 0, "skipped": "one chunk"}}
        return {"loop_closure": self.alignment().loop_closure}

    def _asked(self, **changes) -> Options:
        """The scene's options with those of ``changes`` that are not None (validated)."""
        changes = {name: value for name, value in changes.items() if value is not None}
        return replace(self.options, **changes) if changes else self.options

    def tracker(self) -> Tracker:
        """What tracks are decoded with (one scene, or across chunks); its tracks pass
        through their query points (:func:`d4rt.pipeline.tracking.through_queries`)."""
        if len(self.chunks) == 1:
            return SceneTracker(self.model, self.chunk(0), reference=self.reference,
                                decode_options=self.decode_options(0), num_frames=self.num_frames,
                                cameras=self.cameras)
        return longvideo.ChunkedTracker(self)

    def track(self, points_txy, *, world: bool = True) -> Tracks:
        """3D tracks of points (N,3) given as (t, x, y) continuous pixels of the video."""
        return self.tracker().track(points_txy, world=world)

    def track_all(self, grid: tuple[int, int] | None = None, **options) -> DenseTracks:
        """Paper Algorithm 1 on a (T, h, w) grid (default: the map grid); options of
        :func:`d4rt.pipeline.tracking.track_all_pixels`."""
        return self.tracker().track_all(self.grid() if grid is None else grid, **options)


def _nbytes(encoded) -> int:
    """Bytes of the tensors an encoded chunk holds (scene tokens, keys/values, frames)."""
    def size(value) -> int:
        if isinstance(value, torch.Tensor):
            return value.numel() * value.element_size()
        if isinstance(value, (list, tuple)):
            return sum(map(size, value))
        if isinstance(value, dict):
            return sum(map(size, value.values()))
        return 0

    return size(list(getattr(encoded, "__dict__", {}).values()))
