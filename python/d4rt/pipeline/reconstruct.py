"""``d4rt.encode``, and the one-call ``d4rt.reconstruct`` / ``d4rt.track`` over its Scene."""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from pathlib import PurePath

from d4rt.io.video import as_video
from d4rt.model.loading import load_model
from d4rt.pipeline import precision as precisions
from d4rt.pipeline.intrinsics import given_matrices
from d4rt.pipeline.longvideo import plan_chunks
from d4rt.pipeline.options import Options, make_options, takes_options
from d4rt.pipeline.scene import Scene
from d4rt.pipeline.tracking import validate_points_txy
from d4rt.types import Reconstruction, Tracks
from d4rt.weights import EMBEDDED_MODEL_NOTE, EmbeddedModelWarning


def _chunking(config, chunk_length, overlap) -> tuple[int, int]:
    """(chunk length, overlap) for the model: at most its clip, a multiple of its tubelet
    length; overlap defaults to a quarter of a chunk (both already ints, see Options)."""
    most = config.max_frames
    step = getattr(config, "tubelet", (1,))[0]
    length = most if chunk_length is None else chunk_length
    if not 2 <= length <= most or length % step:
        raise ValueError(f"chunk_length must be an int in [2, {most}] (the model's clip) and a multiple of "
                         f"its tubelet length {step}, got {chunk_length!r}")
    overlap = max(1, length // 4) if overlap is None else overlap
    if not overlap < length:
        raise ValueError(f"overlap must be an int in [1, {length - 1}], got {overlap!r}")
    return int(length), int(overlap)


def given_model(model, device):
    """``model`` None or a name or path loaded by ``d4rt.load_model`` (None: the embedded
    default) on ``device`` (a torch.device; None: CUDA if available); ``device`` None keeps a
    given model where it is. The embedded default says, once, that it is a demo model
    (:class:`d4rt.weights.EmbeddedModelWarning`)."""
    if model is None:
        warnings.warn(EMBEDDED_MODEL_NOTE, EmbeddedModelWarning, stacklevel=4)
    if model is None or isinstance(model, (str, PurePath)):
        return load_model(model, device=device)
    if device is not None and hasattr(model, "to"):
        return model.to(device)
    return model


def prepare_model(model, device, autocast=None, precision=None):
    """(the model to run, its :class:`~d4rt.pipeline.precision.Choice`): ``model`` as
    :func:`given_model` makes it, in the precision ``precision`` / ``autocast`` ask for as
    :func:`d4rt.pipeline.precision.choose` takes them ("auto" probes the hardware's fast
    paths once per model and machine); an int8 choice runs an int8 copy."""
    model = given_model(model, device)
    where = getattr(model, "device", None)  # None: not a D4RT (a test oracle), bf16 under auto
    choice = precisions.choose(model, where, precision, autocast, measure=lambda kind: _probe(model, kind))
    return precisions.model_for(model, choice.precision), choice


def _probe(model, precision: str):
    """(the reconstruction of the probe clip in ``precision``, its seconds): run twice, the
    second timed (the first pays for kernel set-up and weight casts)."""
    def run():
        return reconstruct(precisions.probe_video(), model, precision=precision, resolution=precisions.PROBE_GRID,
                           outputs=("depth",), progress=False)

    run()
    start = time.perf_counter()
    rec = run()
    return rec, time.perf_counter() - start


@takes_options()
def encode(video, model=None, *, options: Options | None = None, **changes) -> Scene:
    """Encode a video once into a :class:`~d4rt.pipeline.scene.Scene` that answers every
    question: ``scene.query(queries)``, ``scene.cameras()``, ``scene.maps(...)``,
    ``scene.reconstruct(...)``, ``scene.track(points_txy)``, ``scene.track_all(grid)``.
    Nothing is encoded until a question needs it.

    video: path (video file or folder of frames) or (T,H,W,3) array/tensor, uint8 or float
    in [0,1].
    model: a D4RT (or anything with encode/decode), or what :func:`d4rt.load_model` takes — a
    known name (``"opend4rt-48"``), a Hub repo id, a d4rt folder or an OpenD4RT checkpoint;
    None: the embedded default checkpoint.
    The scene keeps its options (``scene.options``, with the precision, autocast and the
    chunking resolved; ``scene.precision`` says why that precision); the maps' ones are what
    its ``reconstruct()`` and ``maps()`` decode.
    """
    options = make_options(encode, options, changes)
    frames = as_video(video, stride=options.stride, max_frames=options.max_frames)
    num_frames = frames.shape[0]
    if options.reference >= num_frames:
        raise ValueError(f"reference must be a frame index in [0, {num_frames - 1}], got {options.reference!r}")
    given_matrices(options.intrinsics, *frames.shape[:3])  # intrinsics out of range fail before the model loads
    model, choice = prepare_model(model, options.device, options.autocast, options.precision)
    length, overlap = _chunking(model.config, options.chunk_length, options.overlap)
    options = replace(options, autocast=choice.autocast, precision=choice.precision, chunk_length=length,
                      overlap=overlap)
    scene = Scene(frames, model, options, plan_chunks(num_frames, length, overlap), precision=choice)
    scene.grid()  # a map grid larger than the video fails here, before any encoding
    return scene


@takes_options()
def reconstruct(video, model=None, *, options: Options | None = None, **changes) -> Reconstruction:
    """Reconstruct a video: its cameras and the ``outputs`` maps on the grid ``resolution``,
    one :class:`~d4rt.types.Reconstruction` — ``encode(video, model, ...).reconstruct()``
    (video and model as for :func:`encode`). Maps stream into preallocated arrays: peak
    memory is the outputs, the kept encoded chunks and one batch. Tracks are asked of the
    scene: ``scene = d4rt.encode(video); rec = scene.reconstruct(); scene.track(points)``.
    """
    return encode(video, model, options=make_options(reconstruct, options, changes)).reconstruct()


@takes_options(maps=False)
def track(video, points_txy, model=None, *, world: bool = True, options: Options | None = None,
          **changes) -> Tracks:
    """3D tracks of points (N,3) given as (t, x, y) continuous pixels of ``video``, without
    decoding any map: ``encode(video, model, ...).track(points_txy, world=world)`` (video and
    model as for :func:`encode`; a long video's cameras are fitted to align its chunks).
    world: also the tracks in the world (the reference camera), ``Tracks.points_world``.
    """
    scene = encode(video, model, options=make_options(track, options, changes))
    validate_points_txy(points_txy, scene.num_frames, *scene.video_size)
    return scene.track(points_txy, world=world)
