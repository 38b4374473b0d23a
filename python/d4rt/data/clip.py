"""`Clip`: the one sample structure shared by the trainer, evaluation and dataset readers.

Conventions (shared/DESIGN.md): frames indexed from 0; OpenCV camera axes; pixel (x, y)
has its centre at ((x+0.5)/W, (y+0.5)/H) in normalised coordinates; ``world_to_cam`` maps
world points into camera t (P_cam = R P_world + t).

Readers whose data has no extrinsics (e.g. TAPVid-3D without ``extrinsics_w2c``) set
``world_to_cam`` to the identity for every frame and store camera-frame positions in
``tracks_3d``; ``meta["world"] == "camera"`` marks such clips.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from d4rt.atomic import atomic_dir

# name -> (numpy dtype kind accepted, dtype stored, trailing shape after the leading dims)
_ARRAY_FIELDS: dict[str, tuple[str, type, tuple[int, ...]]] = {
    "video": ("u", np.uint8, (3,)),
    "depth": ("f", np.float32, ()),
    "normals": ("f", np.float32, (3,)),
    "intrinsics": ("f", np.float64, (3, 3)),
    "world_to_cam": ("f", np.float64, (4, 4)),
    "tracks_3d": ("f", np.float32, (3,)),
    "tracks_2d": ("f", np.float32, (2,)),
    "visibility": ("b", np.bool_, ()),
    "track_queries": ("f", np.float64, (3,)),
    "masks": ("iu", np.int16, ()),
}


@dataclass(eq=False)
class Clip:
    """A video with whatever ground truth its source provides (None where absent).

    video: (T, H, W, 3) uint8 RGB.
    depth: (T, H, W) float32 z-depth; invalid pixels are 0 or non-finite.
    normals: (T, H, W, 3) float32 unit normals in the camera axes of each frame, pointing
        toward the camera.
    intrinsics: (T, 3, 3) float64 pinhole K in pixels.
    world_to_cam: (T, 4, 4) float64 extrinsics, P_cam = R P_world + t.
    tracks_3d: (N, T, 3) float32 track positions in WORLD coordinates.
    tracks_2d: (N, T, 2) float32 normalised image positions (pixel-centre convention).
    visibility: (N, T) bool.
    track_queries: (N, 3) float64 query of each track as (t, x_px, y_px) with continuous
        pixel coordinates x_px = u * W, y_px = v * H (pixel (x, y) has centre x+0.5, y+0.5).
    masks: (T, H, W) int16 object ids, 0 = static background.
    name: clip name; source: dataset name; meta: JSON-able dict.

    Floating arrays of another precision are converted to the stored dtype; arrays of the
    wrong kind (e.g. a float video) or inconsistent shapes raise TypeError / ValueError.
    Clips compare by identity (``==`` does not compare arrays).
    """

    video: np.ndarray
    depth: np.ndarray | None = None
    normals: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    world_to_cam: np.ndarray | None = None
    tracks_3d: np.ndarray | None = None
    tracks_2d: np.ndarray | None = None
    visibility: np.ndarray | None = None
    track_queries: np.ndarray | None = None
    masks: np.ndarray | None = None
    name: str = ""
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, (kinds, dtype, _) in _ARRAY_FIELDS.items():
            value = getattr(self, name)
            if value is None:
                continue
            if not isinstance(value, np.ndarray):
                raise TypeError(f"Clip.{name} must be a numpy array or None, got {type(value)}")
            if value.dtype.kind not in kinds:
                raise TypeError(
                    f"Clip.{name} must have dtype {np.dtype(dtype).name} (kind {kinds!r}), "
                    f"got {value.dtype}"
                )
            if name == "masks" and value.dtype != np.int16 and value.size and (
                value.min() < np.iinfo(np.int16).min or value.max() > np.iinfo(np.int16).max
            ):
                raise ValueError("Clip.masks values must fit in int16")
            setattr(self, name, np.ascontiguousarray(value, dtype=dtype))
        self._check_shapes()
        if not isinstance(self.name, str) or not isinstance(self.source, str):
            raise TypeError("Clip.name and Clip.source must be str")
        if not isinstance(self.meta, dict):
            raise TypeError(f"Clip.meta must be a dict, got {type(self.meta)}")
        try:  # normalise to plain JSON types (tuples -> lists) so save/load is lossless
            self.meta = json.loads(json.dumps(self.meta))
        except (TypeError, ValueError) as err:
            raise TypeError(f"Clip.meta must be JSON-serialisable: {err}") from None

    def _check_shapes(self) -> None:
        v = self.video
        if v.ndim != 4 or v.shape[-1] != 3 or min(v.shape[:3]) < 1:
            raise ValueError(f"Clip.video must have shape (T, H, W, 3) with T, H, W >= 1, "
                             f"got {v.shape}")
        T, H, W = v.shape[:3]
        expected = {
            "depth": (T, H, W),
            "normals": (T, H, W, 3),
            "intrinsics": (T, 3, 3),
            "world_to_cam": (T, 4, 4),
            "masks": (T, H, W),
        }
        for name, shape in expected.items():
            value = getattr(self, name)
            if value is not None and value.shape != shape:
                raise ValueError(f"Clip.{name} must have shape {shape}, got {value.shape}")
        tracks = {n: getattr(self, n) for n in ("tracks_3d", "tracks_2d", "visibility")}
        present = [n for n, a in tracks.items() if a is not None]
        if self.track_queries is not None:
            present.append("track_queries")
        if not present:
            return
        sizes = {n: getattr(self, n).shape[0] for n in present}
        N = next(iter(sizes.values()))
        if any(s != N for s in sizes.values()):
            raise ValueError(f"Clip track arrays disagree on the number of tracks N: {sizes}")
        track_shapes = {
            "tracks_3d": (N, T, 3),
            "tracks_2d": (N, T, 2),
            "visibility": (N, T),
            "track_queries": (N, 3),
        }
        for name in present:
            shape = getattr(self, name).shape
            if shape != track_shapes[name]:
                raise ValueError(f"Clip.{name} must have shape {track_shapes[name]}, got {shape}")

    # ------------------------------------------------------------------ shapes and frames
    @property
    def num_frames(self) -> int:
        return self.video.shape[0]

    @property
    def height(self) -> int:
        return self.video.shape[1]

    @property
    def width(self) -> int:
        return self.video.shape[2]

    @property
    def num_tracks(self) -> int:
        for name in ("tracks_3d", "tracks_2d", "visibility", "track_queries"):
            if getattr(self, name) is not None:
                return getattr(self, name).shape[0]
        return 0

    @property
    def cam_to_world(self) -> np.ndarray | None:
        """(T, 4, 4) float64 inverse of ``world_to_cam`` (None when absent)."""
        if self.world_to_cam is None:
            return None
        return np.linalg.inv(self.world_to_cam)

    def tracks_in_camera(self) -> np.ndarray:
        """(N, T, 3) float32: ``tracks_3d`` expressed in the camera of each frame."""
        if self.tracks_3d is None or self.world_to_cam is None:
            raise ValueError("tracks_in_camera needs Clip.tracks_3d and Clip.world_to_cam")
        R = self.world_to_cam[:, :3, :3]
        t = self.world_to_cam[:, :3, 3]
        cam = np.einsum("tij,ntj->nti", R, self.tracks_3d.astype(np.float64)) + t[None]
        return cam.astype(np.float32)

    # ------------------------------------------------------------------ disk I/O
    def save(self, path: str | Path) -> None:
        """Write a lossless compressed ``.npz`` (None fields are simply absent)."""
        arrays = {
            f.name: getattr(self, f.name)
            for f in fields(Clip)
            if f.name in _ARRAY_FIELDS and getattr(self, f.name) is not None
        }
        header = {"name": self.name, "source": self.source, "meta": self.meta, "format": 1}
        arrays["header_json"] = np.array(json.dumps(header))
        np.savez_compressed(Path(path), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Clip:
        """Read a clip written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"Clip.load: no such file {str(path)!r}")
        with np.load(path, allow_pickle=False) as data:
            if "header_json" not in data:
                raise ValueError(f"Clip.load: {str(path)!r} is not a d4rt clip (no header_json)")
            header = json.loads(str(data["header_json"]))
            arrays = {n: data[n] for n in _ARRAY_FIELDS if n in data}
        return Clip(name=header["name"], source=header["source"], meta=header["meta"], **arrays)

    def save_dir(self, path: str | Path) -> Path:
        """Write a clip folder: ``header.json`` + one uncompressed ``<field>.npy`` per array,
        so :meth:`load_dir` can memory-map it. Written under a temporary name and renamed
        (`d4rt.atomic.atomic_dir`), so a folder that exists is complete."""
        path = Path(path)
        with atomic_dir(path) as tmp:
            for name in _ARRAY_FIELDS:
                value = getattr(self, name)
                if value is not None:
                    np.save(tmp / f"{name}.npy", value)
            header = {"name": self.name, "source": self.source, "meta": self.meta, "format": 1,
                      "shapes": clip_shapes(self)}
            (tmp / CLIP_HEADER).write_text(json.dumps(header))
        return path

    @classmethod
    def load_dir(cls, path: str | Path, mmap: bool = True) -> Clip:
        """Read a clip folder written by :meth:`save_dir`; arrays are memory-mapped (read
        from disk only where indexed) unless ``mmap=False``."""
        path = Path(path)
        if not (path / CLIP_HEADER).is_file():
            raise ValueError(f"Clip.load_dir: {str(path)!r} is not a clip folder (no {CLIP_HEADER})")
        header = json.loads((path / CLIP_HEADER).read_text())
        arrays = {n: np.load(path / f"{n}.npy", mmap_mode="r" if mmap else None, allow_pickle=False)
                  for n in header["shapes"]}
        return Clip(name=header["name"], source=header["source"], meta=header["meta"], **arrays)

    def clip_fields(self) -> dict[str, Any]:
        """The `Clip` fields as a dict (drops subclass extras)."""
        return {f.name: getattr(self, f.name) for f in fields(Clip)}


CLIP_HEADER = "header.json"


def clip_shapes(clip: Clip) -> dict[str, list[int]]:
    """{field: shape} of a clip's arrays that are present."""
    return {n: list(getattr(clip, n).shape) for n in _ARRAY_FIELDS if getattr(clip, n) is not None}


def stored_shapes(path: str | Path) -> dict[str, list[int]]:
    """{field: shape} of a saved clip (a ``.npz`` file or a clip folder) without reading
    its arrays (only the headers)."""
    import zipfile

    path = Path(path)
    if path.is_dir():
        if not (path / CLIP_HEADER).is_file():
            raise ValueError(f"{str(path)!r} is not a clip folder (no {CLIP_HEADER})")
        return json.loads((path / CLIP_HEADER).read_text())["shapes"]
    shapes = {}
    try:
        with zipfile.ZipFile(path) as z:
            for member in z.namelist():
                name = member.removesuffix(".npy")
                if name in _ARRAY_FIELDS:
                    with z.open(member) as f:
                        fmt = np.lib.format
                        read = fmt.read_array_header_1_0 if fmt.read_magic(f) == (1, 0) \
                            else fmt.read_array_header_2_0
                        shape = read(f)[0]
                    shapes[name] = list(shape)
    except (OSError, zipfile.BadZipFile, ValueError) as err:
        raise ValueError(f"{str(path)!r} is not a d4rt clip .npz: {err}") from None
    return shapes
