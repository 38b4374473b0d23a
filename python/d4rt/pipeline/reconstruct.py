"""``d4rt.reconstruct``: one call from a video to a complete 4D reconstruction."""

from __future__ import annotations

import numpy as np

from d4rt.device import default_autocast, resolve_device
from d4rt.io.video import as_video
from d4rt.pipeline.cameras import estimate_cameras
from d4rt.pipeline.decoding import encode, query_bar
from d4rt.pipeline.longvideo import reconstruct_chunked
from d4rt.pipeline.maps import (
    DEFAULT_OUTPUTS,
    FrameMaps,
    announce_maps,
    check_outputs,
    count_map_queries,
    decode_maps,
    map_grid,
    sample_colors,
)
from d4rt.pipeline.tracking import SceneTracker, validate_points_txy
from d4rt.types import Reconstruction, Tracks


def _chunking(config, chunk_length, overlap) -> tuple[int, int]:
    """Validated (chunk length, overlap): at most the model's clip, a multiple of its tubelet
    length; overlap defaults to a quarter of a chunk."""
    most = config.max_frames
    step = getattr(config, "tubelet", (1,))[0]
    length = most if chunk_length is None else chunk_length
    if not isinstance(length, (int, np.integer)) or not 2 <= length <= most or length % step:
        raise ValueError(f"chunk_length must be an int in [2, {most}] (the model's clip) and a multiple of "
                         f"its tubelet length {step}, got {chunk_length!r}")
    overlap = max(1, length // 4) if overlap is None else overlap
    if not isinstance(overlap, (int, np.integer)) or not 1 <= overlap < length:
        raise ValueError(f"overlap must be an int in [1, {length - 1}], got {overlap!r}")
    return int(length), int(overlap)


def prepare_model(model, device, autocast):
    """(model on its device, autocast flag): ``model`` None or a name or path is loaded by
    ``d4rt.load_model`` (None: the embedded default) on ``device`` (None: CUDA if available);
    ``device`` None keeps a given model where it is; ``autocast`` None picks bf16 where the
    device runs it fast (d4rt.device.default_autocast)."""
    from pathlib import PurePath

    from d4rt.model.loading import load_model

    target = resolve_device(device) if device is not None else None  # validated up front
    if model is None or isinstance(model, (str, PurePath)):
        model = load_model(model, device=target)
    elif target is not None and hasattr(model, "to"):
        model = model.to(target)
    where = getattr(model, "device", None)
    if autocast is None:
        autocast = default_autocast(where) if where is not None else True
    return model, bool(autocast)


def reconstruct(
    video,
    model=None,
    *,
    resolution=None,
    outputs=DEFAULT_OUTPUTS,
    maps: bool = True,
    device=None,
    reference: int = 0,
    camera_grid: tuple[int, int] = (16, 16),
    robust_cameras: bool = False,
    square_pixels: bool = True,
    chunk_length: int | None = None,
    overlap: int | None = None,
    keep_ratio: float = 0.85,
    batch_size: int | None = None,
    autocast: bool | None = None,
    progress: bool = True,
    stride: int = 1,
    max_frames: int | None = None,
) -> Reconstruction:
    """Reconstruct a video: cameras, maps, and a handle for tracking.

    video: path (video file or folder of frames) or (T,H,W,3) array/tensor, uint8 or float
    in [0,1]. model: a D4RT (or anything with encode/decode); None loads the embedded
    default checkpoint. resolution: grid of the maps — None (default) keeps the video's
    aspect with a long side of twice the model's input size (never above the video's);
    "original" decodes every original pixel (the paper's high-resolution mode); or (h, w).
    outputs: the maps to decode, from ("depth", "confidence", "normals", "points")
    (default: all but normals, what the exports need); ``maps=False`` decodes none (cameras
    and tracking only, see :func:`track`). device: "auto", "cpu", "cuda",
    "cuda:N" (None: a given model's own device, else auto); outputs come back as host numpy
    arrays. autocast: bf16 (None: where the device runs it fast; False: fp32).
    square_pixels: one focal length for both axes, the geometric mean of the per-axis
    estimates in pixels (default; it scores better on held-out clips, and most cameras
    have square pixels); False estimates fx and fy separately. reference: frame whose
    camera is the world. Videos longer than the model's clip (or than ``chunk_length``)
    are cut into chunks overlapping by ``overlap`` frames and aligned by Sim(3) on the
    ``keep_ratio`` most confident overlap points. Peak memory:
    the output arrays plus one chunk's scene and one decoded batch.
    """
    frames = as_video(video, stride=stride, max_frames=max_frames)
    num_frames, height, width, _ = frames.shape
    if not (isinstance(reference, (int, np.integer)) and 0 <= reference < num_frames):
        raise ValueError(f"reference must be a frame index in [0, {num_frames - 1}], got {reference!r}")
    outputs = check_outputs(outputs) if maps else ()
    if batch_size is not None and not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValueError(f"batch_size must be a positive int or None, got {batch_size!r}")
    if not 0 < keep_ratio <= 1:
        raise ValueError(f"keep_ratio must be in (0, 1], got {keep_ratio!r}")
    model, autocast = prepare_model(model, device, autocast)
    grid = map_grid((height, width), resolution, getattr(model.config, "image_size", None))
    options = {"batch_size": batch_size, "autocast": autocast, "progress": progress}
    cameras = {"grid": camera_grid, "robust": robust_cameras, "square_pixels": square_pixels}
    limit, overlap = _chunking(model.config, chunk_length, overlap)
    if num_frames > limit:
        return reconstruct_chunked(frames, model, grid=grid, outputs=outputs, reference=reference,
                                   chunk_length=limit, overlap=overlap, keep_ratio=keep_ratio,
                                   camera_options=cameras, decode_options=options)
    scene = encode(model, frames, autocast=autocast)
    cams = estimate_cameras(model, scene, reference=reference, num_frames=num_frames,
                            **cameras, **options)
    arrays = FrameMaps.allocate(num_frames, grid, outputs)
    total = count_map_queries(num_frames, grid, outputs)
    announce_maps(num_frames, grid, outputs, total, cams.queries_per_second, progress)
    with query_bar(total, "maps", progress) as bar:
        decode_maps(model, scene, arrays, frames=range(num_frames), rows=range(num_frames),
                    reference=reference, decode_options=options, bar=bar)
    return Reconstruction(
        depth=arrays.depth, confidence=arrays.confidence, normals=arrays.normals,
        points=arrays.points, colors=sample_colors(frames, grid) if outputs else None, intrinsics=cams.intrinsics,
        world_to_cam=cams.world_to_cam, camera_ok=cams.ok, reference=reference,
        video_size=(height, width), grid=grid,
        tracker=SceneTracker(model, scene, reference=reference, decode_options=options,
                             num_frames=num_frames),
    )


def track(video, points_txy, model=None, *, world: bool = True, **options) -> Tracks:
    """3D tracks of points (N,3) given as (t, x, y) continuous pixels of ``video``, without
    decoding any map: the video is encoded (chunk by chunk when long), its cameras fitted
    (world tracks are in the reference camera), and only the track queries decoded.
    ``options`` are those of :func:`reconstruct` (device, reference, chunk_length, ...)."""
    frames = as_video(video, stride=options.pop("stride", 1), max_frames=options.pop("max_frames", None))
    validate_points_txy(points_txy, *frames.shape[:3])
    return reconstruct(frames, model, maps=False, **options).track(points_txy, world=world)
