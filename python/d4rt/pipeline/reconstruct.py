"""``d4rt.encode``, and the one-call ``d4rt.reconstruct`` / ``d4rt.track`` over its Scene."""

from __future__ import annotations

import warnings
from pathlib import PurePath

import numpy as np

from d4rt.device import default_autocast, resolve_device
from d4rt.io.video import as_video
from d4rt.model.loading import load_model
from d4rt.pipeline.longvideo import plan_chunks
from d4rt.pipeline.maps import DEFAULT_OUTPUTS, check_outputs
from d4rt.pipeline.scene import DEFAULT_MEMORY_BUDGET, Scene
from d4rt.pipeline.tracking import validate_points_txy
from d4rt.types import Reconstruction, Tracks
from d4rt.weights import EMBEDDED_MODEL_NOTE, EmbeddedModelWarning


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
    device runs it fast (d4rt.device.default_autocast). The embedded default says, once, that
    it is a demo model (:class:`d4rt.weights.EmbeddedModelWarning`)."""
    target = resolve_device(device) if device is not None else None  # validated up front
    if model is None:
        warnings.warn(EMBEDDED_MODEL_NOTE, EmbeddedModelWarning, stacklevel=3)
    if model is None or isinstance(model, (str, PurePath)):
        model = load_model(model, device=target)
    elif target is not None and hasattr(model, "to"):
        model = model.to(target)
    where = getattr(model, "device", None)
    if autocast is None:
        autocast = default_autocast(where) if where is not None else True
    return model, bool(autocast)


def encode(
    video,
    model=None,
    *,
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
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
) -> Scene:
    """Encode a video once into a :class:`~d4rt.pipeline.scene.Scene` that answers every
    question: ``scene.query(queries)``, ``scene.cameras()``, ``scene.maps(...)``,
    ``scene.reconstruct(...)``, ``scene.track(points_txy)``, ``scene.track_all(grid)``.

    video: path (video file or folder of frames) or (T,H,W,3) array/tensor, uint8 or float
    in [0,1]; ``stride`` keeps every n-th frame, ``max_frames`` at most that many.
    model: a D4RT (or anything with encode/decode), or what :func:`d4rt.load_model` takes — a
    known name (``"opend4rt-48"``), a Hub repo id, a d4rt folder or an OpenD4RT checkpoint;
    None: the embedded default checkpoint.
    device: "auto", "cpu", "cuda", "cuda:N" (None: a given model's own device, else auto);
    answers come back as host numpy arrays. autocast: bf16 (None: where the device runs it
    fast; False: fp32). reference: the frame whose camera is the world.
    camera_grid: pixels per frame (h, w) the cameras are fitted on; robust_cameras: Huber
    IRLS pose fits; square_pixels: one focal length for both axes, the geometric mean of
    the per-axis estimates in pixels (default; False estimates fx and fy separately).
    Videos longer than the model's clip (or than ``chunk_length``) are cut into chunks
    overlapping by ``overlap`` frames (default a quarter of a chunk), aligned by Sim(3) on
    the ``keep_ratio`` most confident overlap points; encoded chunks are kept while they
    fit ``memory_budget`` bytes (each is encoded once within it). batch_size: queries per
    decoder batch (None: the model's memory-bounded default); progress: bars on stderr.
    """
    frames = as_video(video, stride=stride, max_frames=max_frames)
    num_frames = frames.shape[0]
    if not (isinstance(reference, (int, np.integer)) and 0 <= reference < num_frames):
        raise ValueError(f"reference must be a frame index in [0, {num_frames - 1}], got {reference!r}")
    if batch_size is not None and not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValueError(f"batch_size must be a positive int or None, got {batch_size!r}")
    if not 0 < keep_ratio <= 1:
        raise ValueError(f"keep_ratio must be in (0, 1], got {keep_ratio!r}")
    if not (isinstance(memory_budget, (int, np.integer)) and memory_budget >= 0):
        raise ValueError(f"memory_budget must be a number of bytes >= 0, got {memory_budget!r}")
    model, autocast = prepare_model(model, device, autocast)
    limit, overlap = _chunking(model.config, chunk_length, overlap)
    return Scene(frames, model, reference=int(reference), chunks=plan_chunks(num_frames, limit, overlap),
                 keep_ratio=keep_ratio, memory_budget=int(memory_budget),
                 camera_options={"grid": camera_grid, "robust": robust_cameras, "square_pixels": square_pixels},
                 decode_options={"batch_size": batch_size, "autocast": autocast, "progress": progress})


def reconstruct(video, model=None, *, resolution=None, outputs=DEFAULT_OUTPUTS, maps: bool = True,
                **options) -> Reconstruction:
    """Reconstruct a video: cameras, maps, and a handle for tracking — ``encode(video,
    model, **options).reconstruct(outputs, resolution)``.

    resolution: grid of the maps — None (default) keeps the video's aspect with a long side
    of twice the model's input size (never above the video's); "original" decodes every
    original pixel (the paper's high-resolution mode); or (h, w). outputs: the maps to
    decode, from ("depth", "confidence", "normals", "points") (default: all but normals,
    what the exports need); ``maps=False`` decodes none (cameras and tracking only, see
    :func:`track`). ``options`` are those of :func:`encode` (device, reference, autocast,
    camera_grid, robust_cameras, square_pixels, chunk_length, overlap, keep_ratio,
    batch_size, progress, stride, max_frames, memory_budget). Maps stream into
    preallocated arrays: peak memory is the outputs, the kept encoded chunks and one batch.
    """
    outputs = check_outputs(outputs) if maps else ()
    return encode(video, model, **options).reconstruct(outputs, resolution)


def track(video, points_txy, model=None, *, world: bool = True, **options) -> Tracks:
    """3D tracks of points (N,3) given as (t, x, y) continuous pixels of ``video``, without
    decoding any map: ``encode(video, model, **options).track(points_txy)`` (a long video's
    cameras are fitted to align its chunks; world tracks are in the reference camera)."""
    scene = encode(video, model, **options)
    validate_points_txy(points_txy, scene.num_frames, *scene.video_size)
    return scene.track(points_txy, world=world)
