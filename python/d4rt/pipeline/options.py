"""The options of ``d4rt.encode`` / ``d4rt.reconstruct`` / ``d4rt.track``, one frozen
record validated once when it is made (the CLI builds it from its flags); what needs the
video or the model (a reference frame past the end, a chunk longer than the model's clip,
a map grid larger than the video) is checked once by ``encode``."""

from __future__ import annotations

import inspect
from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from d4rt.device import resolve_device
from d4rt.io.video import check_frame_selection
from d4rt.pipeline.adaptive import DEFAULT_TOLERANCE, check_tolerance
from d4rt.pipeline.cameras import CAMERA_MODELS, LENS_MODES
from d4rt.pipeline.decoding import PATCH_SOURCES
from d4rt.pipeline.intrinsics import IntrinsicsRows, check_intrinsics
from d4rt.pipeline.maps import DEFAULT_OUTPUTS, check_outputs, check_resolution
from d4rt.pipeline.precision import requested
from d4rt.pipeline.tracking import check_size

#: bytes of encoded chunks (scene tokens, keys/values, frames) a Scene keeps by default
DEFAULT_MEMORY_BUDGET = 4 << 30

ENCODING_DOC = """\
    device: "auto", "cpu", "cuda", "cuda:N" or a torch.device (None: a given model's own
        device, else auto); answers come back as host numpy arrays.
    precision: "fp32", "bf16" (autocast; heads and geometry stay float32), "int8" (the
        encoder's and decoder's linear layers int8, torchao: the ``int8`` extra) or "auto"
        (None): the fastest of them on this machine whose depth stays within 1% and poses
        within 0.1° of fp32's, probed once per model and machine
        (:mod:`d4rt.pipeline.precision`); fp32 where the hardware has no fast bf16 / int8.
    autocast: the older switch: True is precision "bf16", False "fp32" (None: ``precision``).
    reference: the frame whose camera is the world.
    camera_grid: pixels per frame (h, w) the cameras are fitted on.
    robust_cameras: Huber IRLS pose fits.
    static_points: the camera fits weigh each point by 1 − its motion probability
        (:mod:`d4rt.pipeline.motion`) and the chunk alignment drops the points more likely
        moving than not: points on moving objects drop out. Two more queries per point.
    square_pixels: one focal length for both axes, the geometric mean of the per-axis
        estimates in pixels, and a fitted lens (``camera_model``) keeps fx = fy (default;
        False estimates and fits fx and fy separately).
    intrinsics: known pinhole intrinsics in pixels of the frames as read (after ``stride``
        and ``max_frames``): a (3,3) matrix or (fx, fy, cx, cy) for every frame, or (T,3,3)
        / (T,4) one per frame; for a W×H video cx in [0, W], cy in [0, H] and fx, fy in
        [0.05, 100] × max(W, H) (a normalised K is refused as such). The cameras keep them
        (poses still fitted), and the points and tracks are moved onto them (depth
        unchanged). None: estimated.
    camera_model: "pinhole" (default), or a lens with distortion fitted after the pinhole
        focal: "opencv" (k1, k2, p1, p2) or "fisheye" (OPENCV_FISHEYE, k1..k4), by
        Levenberg–Marquardt on the camera grid's points (confidence-weighted, Huber), which
        also refines the focal (one for both axes with ``square_pixels``), cx, cy. Points
        stay as decoded (3D); what maps pixels to rays (tracks' query points, the COLMAP
        export) uses the fitted lens.
    lens: with a lens ``camera_model``, "shared" (default): one lens (focal, principal
        point, distortion) for the whole video — chunks included — fitted on every frame's
        points from the median pinhole estimate; "per_frame": one per frame, for zooming
        videos (8 parameters per frame fit the decoded points' errors too). A pinhole
        ignores it (its focal is per frame).
    chunk_length, overlap, keep_ratio: videos longer than the model's clip (or than
        ``chunk_length``, a multiple of the model's tubelet length) are cut into chunks
        overlapping by ``overlap`` frames (None: a quarter of a chunk), aligned by Sim(3)
        on the ``keep_ratio`` most confident points of their shared frames.
    loop_closure: for chunked videos, find revisits between non-adjacent chunks (similar
        encoder features, verified by a confident Sim(3) fit through a bridge clip of both)
        and optimise every chunk's Sim(3) over a pose graph; the report (loops found, the
        correction applied) is ``metadata["loop_closure"]`` of the reconstruction.
    memory_budget: bytes of encoded chunks kept (each chunk is encoded once within it).
    patches: where the decoder's RGB patches come from — "original" frames (the paper's
        high-resolution decoding) or the "input" frames resized for the encoder; None: the
        model's own setting. With ``resolution`` it picks the high-resolution configs.
    batch_size: queries per decoder batch (None: the model's memory-bounded default).
    progress: progress bars on stderr.
    stride, max_frames: keep every ``stride``-th frame of the video, at most ``max_frames``.
"""

MAPS_DOC = """\
    resolution: grid of the maps — None keeps the video's aspect with a long side of twice
        the model's input size (never above the video's); "original" decodes every
        original pixel (the paper's high-resolution mode); or (h, w).
    outputs: the maps to decode, from ("depth", "confidence", "normals", "points", "motion")
        (default: depth, confidence, points — what the exports need; motion: the
        probability that each pixel's surface point moves, :mod:`d4rt.pipeline.motion`).
    maps: False decodes no map (cameras and tracks only).
    map_sampling: "dense" decodes every grid pixel (default); "adaptive" decodes a coarse
        lattice and refines only where interpolating it would miss (depth and point edges,
        confidence and motion changes, image edges), interpolating the rest
        (:mod:`d4rt.pipeline.adaptive`): the same maps at a fraction of the queries.
    map_tolerance: adaptive maps' allowed relative depth error where interpolated
        (default 0.002; confidence, normals and motion are scaled from it).
"""

#: how maps are sampled: every pixel, or coarse-to-fine (d4rt.pipeline.adaptive)
MAP_SAMPLINGS = ("dense", "adaptive")
#: the Options that only say which maps to decode
MAP_FIELDS = ("resolution", "outputs", "maps", "map_sampling", "map_tolerance")


@dataclass(frozen=True)
class Options:
    device: torch.device | str | None = None
    autocast: bool | None = None
    precision: str | None = None
    reference: int = 0
    camera_grid: tuple[int, int] = (16, 16)
    robust_cameras: bool = False
    static_points: bool = False
    square_pixels: bool = True
    intrinsics: IntrinsicsRows | None = None
    camera_model: str = "pinhole"
    lens: str = "shared"
    chunk_length: int | None = None
    overlap: int | None = None
    keep_ratio: float = 0.85
    loop_closure: bool = False
    memory_budget: int = DEFAULT_MEMORY_BUDGET
    patches: str | None = None
    batch_size: int | None = None
    progress: bool = True
    stride: int = 1
    max_frames: int | None = None
    resolution: str | tuple[int, int] | None = None
    outputs: tuple[str, ...] = DEFAULT_OUTPUTS
    maps: bool = True
    map_sampling: str = "dense"
    map_tolerance: float = DEFAULT_TOLERANCE

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        if self.device is not None:
            put("device", resolve_device(self.device))
        for name in ("robust_cameras", "static_points", "square_pixels", "loop_closure", "progress", "maps") + (
                ("autocast",) if self.autocast is not None else ()):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
            put(name, bool(getattr(self, name)))
        requested(self.precision, self.autocast)  # a known precision, not contradicting autocast
        if not (_is_int(self.reference) and self.reference >= 0):
            raise ValueError(f"reference must be a frame index (an int >= 0), got {self.reference!r}")
        put("camera_grid", check_size(self.camera_grid, "camera_grid"))
        put("intrinsics", check_intrinsics(self.intrinsics))
        if self.camera_model not in CAMERA_MODELS:
            raise ValueError(f"camera_model must be one of {CAMERA_MODELS}, got {self.camera_model!r}")
        if self.lens not in LENS_MODES:
            raise ValueError(f"lens must be one of {LENS_MODES}, got {self.lens!r}")
        if self.camera_model != "pinhole" and self.intrinsics is not None:
            raise ValueError(f"camera_model={self.camera_model!r} fits the intrinsics, which intrinsics= gives: "
                             "pass one of them")
        if self.chunk_length is not None and not (_is_int(self.chunk_length) and self.chunk_length >= 2):
            raise ValueError(f"chunk_length must be an int in [2, the model's clip] or None, got "
                             f"{self.chunk_length!r}")
        top = None if self.chunk_length is None else self.chunk_length - 1
        if self.overlap is not None and not (_is_int(self.overlap) and 1 <= self.overlap <= (top or self.overlap)):
            raise ValueError(f"overlap must be an int in [1, {top or 'chunk_length - 1'}] or None, "
                             f"got {self.overlap!r}")
        if not 0 < self.keep_ratio <= 1:
            raise ValueError(f"keep_ratio must be in (0, 1], got {self.keep_ratio!r}")
        if not (_is_int(self.memory_budget) and self.memory_budget >= 0):
            raise ValueError(f"memory_budget must be a number of bytes >= 0, got {self.memory_budget!r}")
        if self.batch_size is not None and not (_is_int(self.batch_size) and self.batch_size >= 1):
            raise ValueError(f"batch_size must be a positive int or None, got {self.batch_size!r}")
        if self.patches not in (None, *PATCH_SOURCES):
            raise ValueError(f"patches must be 'original', 'input' or None (the model's), got {self.patches!r}")
        check_frame_selection(self.stride, self.max_frames)
        put("resolution", check_resolution(self.resolution))
        put("outputs", check_outputs(self.outputs))
        if self.map_sampling not in MAP_SAMPLINGS:
            raise ValueError(f"map_sampling must be one of {MAP_SAMPLINGS}, got {self.map_sampling!r}")
        put("map_tolerance", check_tolerance(self.map_tolerance))

    @property
    def decode_options(self) -> dict:
        """The keywords of :func:`d4rt.pipeline.decoding.decode`: batch_size, autocast, progress."""
        return {"batch_size": self.batch_size, "autocast": self.autocast, "progress": self.progress}

    @property
    def pose_options(self) -> dict:
        """The fit keywords of :func:`d4rt.pipeline.cameras.fit_cameras` (and decoding's)."""
        return {"grid": self.camera_grid, "robust": self.robust_cameras, "square_pixels": self.square_pixels,
                "static_points": self.static_points, **self.decode_options}

    @property
    def camera_options(self) -> dict:
        """The fit keywords of :func:`d4rt.pipeline.cameras.estimate_cameras` (and decoding's)."""
        return {**self.pose_options, "camera_model": self.camera_model, "lens": self.lens}


Options.__doc__ = f"""What :func:`d4rt.encode`, :func:`d4rt.reconstruct` and :func:`d4rt.track`
take besides the video and the model; frozen, validated when made (ValueError naming the
option). ``dataclasses.replace(options, ...)`` makes a changed copy.

Encoding and questions:
{ENCODING_DOC}
Maps (what ``Scene.reconstruct()`` / ``Scene.maps()`` decode unless asked otherwise):
{MAPS_DOC}"""


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def takes_options(maps: bool = True):
    """Decorate ``function(..., options=None, **changes)``: its signature (``help``, IDEs)
    lists every Options field (the maps' ones only when ``maps``) as a keyword with its
    default, and its docstring ends with their descriptions."""
    names = [f.name for f in fields(Options) if maps or f.name not in MAP_FIELDS]

    def decorate(function):
        signature = inspect.signature(function)
        own = [p for p in signature.parameters.values() if p.kind is not p.VAR_KEYWORD]
        defaults = Options()
        extra = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=getattr(defaults, name))
                 for name in names]
        function.__signature__ = signature.replace(parameters=own + extra)
        heading = "\n    Options (keywords, or ``options=`` a :class:`d4rt.Options` they change):\n"
        function.__doc__ = (function.__doc__ or "") + heading + ENCODING_DOC + (MAPS_DOC if maps else "")
        function.option_names = frozenset(names)
        return function

    return decorate


def make_options(function, options: Options | None, changes: dict) -> Options:
    """``options`` (default: the defaults) with ``changes``, keywords of ``function`` (a
    :func:`takes_options` function); TypeError for a keyword it does not take."""
    unknown = sorted(set(changes) - function.option_names)
    if unknown:
        raise TypeError(f"{function.__name__}() got unexpected keyword argument(s) {', '.join(unknown)}")
    if options is None:
        return Options(**changes)
    if not isinstance(options, Options):
        raise TypeError(f"options must be a d4rt.Options, got {type(options).__name__}")
    return replace(options, **changes) if changes else options
