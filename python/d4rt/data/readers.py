"""Readers for videos and real datasets on disk, each returning a `Clip`.

Formats (exact layouts in docs/data.md):
- videos (mp4, ...) and folders of frames: `read_video`;
- MPI Sintel (.dpt depth, .cam cameras): `read_sintel`, `list_sintel`, `read_dpt`/`write_dpt`,
  `read_cam`/`write_cam`;
- TAPVid-3D .npz: `read_tapvid3d`;
- PointOdyssey sequence folders (anno.npz, rgbs/, depths/): `read_pointodyssey`;
- Dynamic Replica (frame_annotations_<split>.jgz + per-frame files): `read_dynamic_replica`,
  `list_dynamic_replica`;
- a generic folder (frames/ + optional depth/, intrinsics, poses): `read_folder`.

2D positions given in pixels by a dataset are converted with u = x / W, v = y / H (continuous
pixel coordinates whose pixel (x, y) spans [x, x+1) — the D4RT convention).
"""

from __future__ import annotations

import gzip
import io
import json
import re
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from d4rt.data.clip import Clip

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".gif")
SINTEL_TAG = 202021.25


# ---------------------------------------------------------------------------- frames and videos
def natural_key(name: str) -> list:
    """Sort key that orders 'frame_2' before 'frame_10'."""
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def list_images(folder: str | Path) -> list[Path]:
    """Image files of a folder, naturally sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"not a folder of frames: {str(folder)!r}")
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    return sorted(files, key=lambda p: natural_key(p.name))


def read_image(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of one image file (grey / RGBA / 16-bit converted to 8-bit RGB)."""
    try:
        with Image.open(path) as im:
            if im.mode in ("I;16", "I;16B", "I"):
                arr = np.asarray(im, dtype=np.float64)
                im = Image.fromarray((arr / max(arr.max(), 1.0) * 255).astype(np.uint8))
            return np.asarray(im.convert("RGB"))
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot read image {str(path)!r}: {err}") from None


def folder_kind(folder: str | Path) -> str:
    """"frames" for a folder of images, "videos" for a folder of video files.

    A folder is a frame folder only when it holds no video files: one holding both, or
    neither, is a ValueError naming what was found.
    """
    folder = Path(folder)
    files = [p for p in folder.iterdir() if p.is_file()] if folder.is_dir() else []
    videos = sorted(p.name for p in files if p.suffix.lower() in VIDEO_SUFFIXES)
    images = sorted((p.name for p in files if p.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)
    if videos and images:
        raise ValueError(f"folder {str(folder)!r} holds both videos ({_some(videos)}) and images "
                         f"({_some(images)}): give the videos one by one, or move the frames into a "
                         "folder of their own")
    if not (videos or images):
        raise ValueError(f"folder {str(folder)!r} holds no videos ({', '.join(VIDEO_SUFFIXES)}) "
                         f"and no images ({', '.join(IMAGE_SUFFIXES)})")
    return "videos" if videos else "frames"


def _some(names: list[str], shown: int = 3) -> str:
    """'a, b, c and 4 more' of a list of file names."""
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def check_frame_selection(stride: int, max_frames: int | None) -> None:
    """Validate the ``stride`` / ``max_frames`` arguments of the video readers."""
    if not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride must be a positive int, got {stride!r}")
    if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
        raise ValueError(f"max_frames must be a positive int or None, got {max_frames!r}")


def _select(n: int, stride: int, max_frames: int | None) -> list[int]:
    return list(range(0, n, stride))[:max_frames]


def read_video(path: str | Path, stride: int = 1, max_frames: int | None = None) -> np.ndarray:
    """(T, H, W, 3) uint8 RGB frames of a video file or a folder of images (natural order).

    Keeps frames 0, stride, 2*stride, ... and at most ``max_frames`` of them.
    """
    check_frame_selection(stride, max_frames)
    path = Path(path)
    if path.is_dir():
        if folder_kind(path) == "videos":
            raise ValueError(f"folder {str(path)!r} holds videos, not frames: give one video file, "
                             "or the folder to `d4rt reconstruct` (one output folder per video)")
        files = list_images(path)
        chosen = _select(len(files), stride, max_frames)
        return _stack_frames((read_image(files[i]) for i in chosen), len(chosen), path)
    if path.is_file():
        return _read_video_file(path, stride, max_frames)
    raise ValueError(f"no such video file or folder: {str(path)!r}")


class FrameError(ValueError):
    """Frames that were read but cannot form one video (none, or of different sizes)."""


def _stack_frames(frames, capacity: int | None, path: Path) -> np.ndarray:
    """(T, H, W, 3) array of ``frames`` copied in one at a time into an array allocated for
    ``capacity`` (doubled when more arrive): peak memory ≈ one copy of the video, never a
    list of frames beside the stacked array (glibc keeps freed frame buffers resident)."""
    out, count = None, 0
    for frame in frames:
        if out is None:
            out = np.empty((max(capacity or 16, 1), *frame.shape), frame.dtype)
        elif frame.shape != out.shape[1:]:
            raise FrameError(f"frames of {str(path)!r} differ in size: {out.shape[1:]} and {frame.shape}")
        if count == len(out):
            grown = np.empty((2 * count, *out.shape[1:]), out.dtype)
            grown[:count] = out
            out = grown
        out[count] = frame
        count += 1
    if out is None:
        raise FrameError(f"video {str(path)!r} holds no frames")
    return out[:count]


def _read_video_file(path: Path, stride: int, max_frames: int | None) -> np.ndarray:
    import imageio.v2 as iio

    if path.stat().st_size == 0:
        raise ValueError(f"cannot read video {str(path)!r}: the file is empty (0 bytes)")

    def frames(reader):
        kept = 0
        for i, frame in enumerate(reader):
            if max_frames is not None and kept >= max_frames:
                break
            if i % stride == 0:
                frame = np.asarray(frame)
                if frame.ndim == 2:
                    frame = np.repeat(frame[..., None], 3, -1)
                kept += 1
                yield frame[..., :3].astype(np.uint8, copy=False)

    try:
        reader = iio.get_reader(path)
        try:
            total = reader.count_frames() if hasattr(reader, "count_frames") else None
            _check_complete(path, total, reader.get_meta_data())
            capacity = len(_select(total, stride, max_frames)) if total else None
            return _stack_frames(frames(reader), capacity, path)
        finally:
            reader.close()
    except FrameError:
        raise
    except Exception as err:  # imageio raises many types (and ffmpeg's whole log) for broken files
        reason = next((line.strip() for line in str(err).splitlines() if line.strip()), type(err).__name__)
        raise ValueError(f"cannot read video {str(path)!r}: not a readable video file ({reason})") from None


class TruncatedVideoWarning(UserWarning):
    """A video file decodes to fewer frames than its container announces."""


def _check_complete(path: Path, decoded: int | None, meta: dict) -> None:
    """Warn when ``decoded`` frames fall short of duration × fps, the container's own count
    (a truncated download or copy: the frames that decode are used)."""
    duration, fps = meta.get("duration"), meta.get("fps")
    if decoded is None or not duration or not fps or not np.isfinite(duration * fps):
        return
    announced = round(duration * fps)
    if decoded < announced - max(2, 0.02 * announced):
        warnings.warn(f"video {str(path)!r}: read {decoded} of the {announced} frames its container "
                      f"announces ({duration:g} s at {fps:g} fps); the file looks truncated, only the "
                      "frames that decode are used", TruncatedVideoWarning, stacklevel=2)


def _k_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _homogeneous(m: np.ndarray) -> np.ndarray:
    """(..., 3, 4) or (..., 4, 4) -> (..., 4, 4) float64."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape[-2:] == (4, 4):
        return m
    out = np.zeros((*m.shape[:-2], 4, 4))
    out[..., :3, :] = m
    out[..., 3, 3] = 1.0
    return out


# ---------------------------------------------------------------------------- MPI Sintel
def write_dpt(path: str | Path, depth: np.ndarray) -> None:
    """Write a Sintel .dpt: float32 tag 202021.25, int32 width, int32 height, float32 rows."""
    depth = np.asarray(depth, dtype="<f4")
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    with open(path, "wb") as f:
        f.write(np.array([SINTEL_TAG], "<f4").tobytes())
        f.write(np.array([depth.shape[1], depth.shape[0]], "<i4").tobytes())
        f.write(depth.tobytes())


def read_dpt(path: str | Path) -> np.ndarray:
    """(H, W) float32 depth of a Sintel .dpt file."""
    data = Path(path).read_bytes()
    if len(data) < 12 or np.frombuffer(data[:4], "<f4")[0] != np.float32(SINTEL_TAG):
        raise ValueError(f"{str(path)!r} is not a Sintel .dpt file (bad tag)")
    w, h = np.frombuffer(data[4:12], "<i4")
    if w < 1 or h < 1 or len(data) != 12 + 4 * int(w) * int(h):
        raise ValueError(f"{str(path)!r}: size {w}x{h} does not match the file length")
    return np.frombuffer(data[12:], "<f4").reshape(int(h), int(w)).astype(np.float32)


def write_cam(path: str | Path, K: np.ndarray, world_to_cam: np.ndarray) -> None:
    """Write a Sintel .cam: float32 tag, 3x3 intrinsics M, 3x4 world->camera N (float64)."""
    K = np.asarray(K, dtype="<f8")
    N = _homogeneous(world_to_cam)[:3].astype("<f8")
    if K.shape != (3, 3):
        raise ValueError(f"K must be (3, 3), got {K.shape}")
    with open(path, "wb") as f:
        f.write(np.array([SINTEL_TAG], "<f4").tobytes())
        f.write(K.tobytes())
        f.write(N.tobytes())


def read_cam(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(K (3,3), world_to_cam (4,4)) float64 from a Sintel .cam file."""
    data = Path(path).read_bytes()
    if len(data) != 4 + 8 * 21 or np.frombuffer(data[:4], "<f4")[0] != np.float32(SINTEL_TAG):
        raise ValueError(f"{str(path)!r} is not a Sintel .cam file (bad tag or length)")
    values = np.frombuffer(data[4:], "<f8")
    return values[:9].reshape(3, 3).copy(), _homogeneous(values[9:].reshape(3, 4))


def list_sintel(root: str | Path, split: str = "training", pass_name: str = "final") -> list[str]:
    """Sequence names under ``root/<split>/<pass_name>/``, sorted."""
    folder = Path(root) / split / pass_name
    if not folder.is_dir():
        raise ValueError(f"no Sintel pass folder {str(folder)!r}")
    return sorted(p.name for p in folder.iterdir() if p.is_dir())


def read_sintel(root: str | Path, sequence: str, pass_name: str = "final",
                split: str = "training") -> Clip:
    """One Sintel sequence: frames of ``pass_name`` ("final" | "clean"), and where present
    depth (``<split>/depth/<seq>/*.dpt``) and cameras (``<split>/camdata_left/<seq>/*.cam``)."""
    if pass_name not in ("final", "clean"):
        raise ValueError(f"pass_name must be 'final' or 'clean', got {pass_name!r}")
    base = Path(root) / split
    frames = list_images(base / pass_name / sequence)
    if not frames:
        raise ValueError(f"no frames in {str(base / pass_name / sequence)!r}")
    video = np.stack([read_image(f) for f in frames])
    depth = intrinsics = world_to_cam = None
    depth_files = [base / "depth" / sequence / (f.stem + ".dpt") for f in frames]
    if all(p.is_file() for p in depth_files):
        depth = np.stack([read_dpt(p) for p in depth_files])
    cam_files = [base / "camdata_left" / sequence / (f.stem + ".cam") for f in frames]
    if all(p.is_file() for p in cam_files):
        cams = [read_cam(p) for p in cam_files]
        intrinsics = np.stack([c[0] for c in cams])
        world_to_cam = np.stack([c[1] for c in cams])
    return Clip(video=video, depth=depth, intrinsics=intrinsics, world_to_cam=world_to_cam,
                name=sequence, source="sintel", meta={"pass": pass_name, "split": split})


# ---------------------------------------------------------------------------- TAPVid-3D
def _decode_images(encoded) -> np.ndarray:
    frames = []
    for i, b in enumerate(encoded):
        try:
            with Image.open(io.BytesIO(bytes(b))) as im:
                frames.append(np.asarray(im.convert("RGB")))
        except OSError as err:
            raise ValueError(f"cannot decode image {i}: {err}") from None
    return np.stack(frames)


def read_tapvid3d(path: str | Path) -> Clip:
    """A TAPVid-3D .npz: ``images_jpeg_bytes`` (T,), ``tracks_XYZ`` (T,N,3) camera metres,
    ``visibility`` (T,N), ``queries_xyt`` (N,3) as (x px, y px, t), ``fx_fy_cx_cy`` (4,),
    optional ``extrinsics_w2c`` (T,4,4).

    Without extrinsics the clip's world is each frame's camera: ``world_to_cam`` = identity and
    ``tracks_3d`` = the camera-frame positions (``meta["world"] = "camera"``). With them,
    ``tracks_3d`` is in that world. ``meta["fx_fy_cx_cy"]`` keeps the intrinsics exactly.

    The file is read without pickle: tapnet's scripts store the frames as a fixed-width
    bytes array. A field stored as pickled Python objects (an object array) is refused with
    a ValueError, since unpickling a file can run any code in it.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no such TAPVid-3D file {str(path)!r}")
    with np.load(path, allow_pickle=False) as data:
        missing = {"images_jpeg_bytes", "tracks_XYZ", "visibility", "queries_xyt",
                   "fx_fy_cx_cy"} - set(data.files)
        if missing:
            raise ValueError(f"{str(path)!r} lacks TAPVid-3D keys {sorted(missing)}")

        def field(key: str) -> np.ndarray:
            try:
                return data[key]
            except ValueError as err:
                if "allow_pickle" not in str(err):
                    raise
                raise ValueError(
                    f"{str(path)!r}: {key} holds pickled Python objects, which d4rt does not "
                    "load from files it did not write (unpickling can run arbitrary code); "
                    "if you trust the file, re-save the field as a plain array "
                    "(frames: np.asarray(list(frames)), fixed-width bytes)") from None

        video = _decode_images(field("images_jpeg_bytes"))
        xyz = np.asarray(field("tracks_XYZ"), dtype=np.float64)
        vis = np.asarray(field("visibility")).astype(bool)
        queries = np.asarray(field("queries_xyt"), dtype=np.float64)
        f = np.asarray(field("fx_fy_cx_cy"), dtype=np.float64).reshape(-1)
        w2c = field("extrinsics_w2c") if "extrinsics_w2c" in data.files else None
    T, H, W = video.shape[:3]
    if xyz.ndim != 3 or xyz.shape[0] != T or xyz.shape[2] != 3 or vis.shape != xyz.shape[:2]:
        raise ValueError(f"{str(path)!r}: tracks_XYZ {xyz.shape} / visibility {vis.shape} "
                         f"do not match (T={T}, N, 3)")
    if f.shape != (4,):
        raise ValueError(f"{str(path)!r}: fx_fy_cx_cy must have 4 values, got {f.shape}")
    fx, fy, cx, cy = f
    with np.errstate(divide="ignore", invalid="ignore"):
        x = fx * xyz[..., 0] / xyz[..., 2] + cx
        y = fy * xyz[..., 1] / xyz[..., 2] + cy
    tracks_2d = np.nan_to_num(np.stack([x / W, y / H], -1), nan=0.0, posinf=0.0, neginf=0.0)
    K = np.broadcast_to(_k_matrix(fx, fy, cx, cy), (T, 3, 3))
    if w2c is None:
        world_to_cam = np.broadcast_to(np.eye(4), (T, 4, 4))
        tracks_3d = xyz
        world = "camera"
    else:
        world_to_cam = _homogeneous(w2c)
        c2w = np.linalg.inv(world_to_cam)
        tracks_3d = np.einsum("tij,tnj->tni", c2w[:, :3, :3], xyz) + c2w[:, None, :3, 3]
        world = "extrinsics_w2c"
    return Clip(
        video=video, intrinsics=np.array(K), world_to_cam=np.array(world_to_cam),
        tracks_3d=tracks_3d.transpose(1, 0, 2), tracks_2d=tracks_2d.transpose(1, 0, 2),
        visibility=vis.T, track_queries=queries[:, [2, 0, 1]],
        name=path.stem, source="tapvid3d",
        meta={"fx_fy_cx_cy": [float(v) for v in f], "world": world},
    )


# ---------------------------------------------------------------------------- PointOdyssey
def read_pointodyssey(sequence_dir: str | Path, depth_max: float = 1000.0,
                      frames: list[int] | None = None) -> Clip:
    """A PointOdyssey sequence folder: ``rgbs/rgb_%05d.jpg``, optional ``depths/depth_%05d.png``
    (uint16, depth = value / 65535 * depth_max), and ``anno.npz`` with ``trajs_2d`` (T,N,2) px,
    ``trajs_3d`` (T,N,3) world, ``visibs`` (T,N), optional ``valids`` (T,N), ``intrinsics``
    (T,3,3) and ``extrinsics`` (T,4,4) world->camera. Tracks not valid at a frame are marked
    not visible there; ``meta["valid_fraction"]`` reports how many were. ``frames`` (indices
    into the sequence, default all) selects the frames read."""
    seq = Path(sequence_dir)
    files = list_images(seq / "rgbs")
    if not files:
        raise ValueError(f"no frames in {str(seq / 'rgbs')!r}")
    T_all = len(files)
    frames = list(range(T_all)) if frames is None else list(frames)
    video = _stack_frames((read_image(files[i]) for i in frames), len(frames), seq / "rgbs")
    T, H, W = video.shape[:3]
    anno_path = seq / "anno.npz"
    if not anno_path.is_file():
        raise ValueError(f"no anno.npz in {str(seq)!r}: a PointOdyssey sequence needs its tracks")
    with np.load(anno_path, allow_pickle=False) as anno:
        missing = {"trajs_2d", "trajs_3d", "visibs", "intrinsics", "extrinsics"} - set(anno.files)
        if missing:
            raise ValueError(f"{str(anno_path)!r} lacks keys {sorted(missing)}")
        if len(anno["intrinsics"]) != T_all:
            raise ValueError(f"{str(anno_path)!r}: annotations cover {len(anno['intrinsics'])} frames, "
                             f"rgbs/ holds {T_all}")
        t2d = np.asarray(anno["trajs_2d"][frames], dtype=np.float64)
        t3d = np.asarray(anno["trajs_3d"][frames], dtype=np.float32)
        vis = np.asarray(anno["visibs"][frames]).astype(bool)
        valid = np.asarray(anno["valids"][frames]).astype(bool) if "valids" in anno.files else None
        K = np.asarray(anno["intrinsics"][frames], dtype=np.float64)
        w2c = _homogeneous(anno["extrinsics"][frames])
    if t2d.shape[0] != T or K.shape != (T, 3, 3) or w2c.shape != (T, 4, 4):
        raise ValueError(f"{str(anno_path)!r}: trajs_2d {t2d.shape}, intrinsics {K.shape} and extrinsics "
                         f"{w2c.shape} do not match the {T} frames read")
    meta = {}
    if valid is not None:
        vis = vis & valid
        meta["valid_fraction"] = float(valid.mean())
    depth = None
    depth_files = list_images(seq / "depths") if (seq / "depths").is_dir() else []
    if depth_files:
        if len(depth_files) != T_all:
            raise ValueError(f"{str(seq)!r}: {len(depth_files)} depth files for {T_all} frames")
        depth = np.stack([read_depth_png(depth_files[i], 65535.0 / depth_max) for i in frames])
    return Clip(video=video, depth=depth, intrinsics=K, world_to_cam=w2c,
                tracks_3d=t3d.transpose(1, 0, 2),
                tracks_2d=(t2d / [W, H]).transpose(1, 0, 2).astype(np.float32),
                visibility=vis.T, name=seq.name, source="pointodyssey", meta=meta)


def read_depth_png(path: str | Path, scale: float) -> np.ndarray:
    """(H, W) float32 depth = uint16 value / scale (value 0 = invalid -> 0)."""
    with Image.open(path) as im:
        raw = np.asarray(im)
    if raw.ndim != 2 or raw.dtype.kind not in "ui":
        raise ValueError(f"{str(path)!r} is not a single-channel 16-bit depth png ({raw.dtype})")
    return (raw.astype(np.float64) / scale).astype(np.float32)


def write_depth_png(path: str | Path, depth: np.ndarray, scale: float) -> None:
    """Write depth as a uint16 png of round(depth * scale) (must fit 0..65535)."""
    value = np.round(np.asarray(depth, dtype=np.float64) * scale)
    if value.min() < 0 or value.max() > 65535:
        raise ValueError(f"depth * scale must lie in [0, 65535], "
                         f"got [{value.min()}, {value.max()}]")
    Image.fromarray(value.astype(np.uint16)).save(path)


# ---------------------------------------------------------------------------- Dynamic Replica
def _dr_annotations(root: Path, split: str) -> list[dict]:
    path = root / split / f"frame_annotations_{split}.jgz"
    if not path.is_file():
        raise ValueError(f"no Dynamic Replica annotations {str(path)!r}")
    with gzip.open(path, "rt", encoding="utf8") as f:
        return json.load(f)


def list_dynamic_replica(root: str | Path, split: str = "valid") -> list[str]:
    """Sequence names of a Dynamic Replica split, sorted."""
    return sorted({a["sequence_name"] for a in _dr_annotations(Path(root), split)})


def pytorch3d_camera(viewpoint: dict, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV (K, world_to_cam) of a PyTorch3D camera (row-vector R, T; NDC intrinsics)."""
    R = np.asarray(viewpoint["R"], dtype=np.float64)
    T = np.asarray(viewpoint["T"], dtype=np.float64)
    fmt = viewpoint.get("intrinsics_format", "ndc_isotropic")
    if fmt == "ndc_isotropic":
        s = np.array([min(H, W) / 2.0] * 2)
    elif fmt == "ndc_norm_image_bounds":
        s = np.array([W / 2.0, H / 2.0])
    else:
        raise ValueError(f"unknown Dynamic Replica intrinsics_format {fmt!r}")
    f = np.asarray(viewpoint["focal_length"], dtype=np.float64) * s
    c = np.array([W / 2.0, H / 2.0]) - np.asarray(viewpoint["principal_point"], np.float64) * s
    flip = np.diag([-1.0, -1.0, 1.0])  # PyTorch3D camera axes: x left, y up
    w2c = np.eye(4)
    w2c[:3, :3] = flip @ R.T
    w2c[:3, 3] = flip @ T
    return _k_matrix(f[0], f[1], c[0], c[1]), w2c


def dynamic_replica_frames(root: str | Path, sequence: str, split: str = "valid",
                           camera: str = "left") -> list[dict]:
    """The annotation entries of one sequence and camera, in frame_number order."""
    frames = sorted((a for a in _dr_annotations(Path(root), split)
                     if a["sequence_name"] == sequence and a.get("camera_name", camera) == camera),
                    key=lambda a: a["frame_number"])
    if not frames:
        raise ValueError(f"no frames of sequence {sequence!r} (camera {camera!r}) in {split!r}")
    return frames


def read_dynamic_replica(root: str | Path, sequence: str, split: str = "valid",
                         camera: str = "left") -> Clip:
    """One sequence (one camera) of a Dynamic Replica split (``frame_annotations_<split>.jgz``).

    Per frame (paths relative to ``root/<split>``): ``image.path``; optional ``depth.path``
    (16-bit png holding float16 bits) times ``depth.scale_adjustment``; optional ``viewpoint``
    (PyTorch3D R, T, focal_length, principal_point, intrinsics_format); optional
    ``trajectories.path``, a torch file with ``traj_2d`` (N,2+) px, ``traj_3d_world`` (N,3)
    and ``verts_inds_vis`` (N,).
    """
    entries = dynamic_replica_frames(root, sequence, split, camera)
    return dynamic_replica_clip(root, split, entries, sequence, camera)


def dynamic_replica_clip(root: str | Path, split: str, entries: list[dict], name: str, camera: str) -> Clip:
    """The Clip of annotation ``entries`` (one sequence and camera, in frame order) of ``split``."""
    base = Path(root) / split
    video = np.stack([read_image(base / a["image"]["path"]) for a in entries])
    T, H, W = video.shape[:3]
    depth = K = w2c = None
    if all(a.get("depth") for a in entries):
        depth = np.stack([read_float16_png(base / a["depth"]["path"])
                          * float(a["depth"].get("scale_adjustment", 1.0)) for a in entries])
        depth[~np.isfinite(depth)] = 0.0
    if all(a.get("viewpoint") for a in entries):
        cams = [pytorch3d_camera(a["viewpoint"], H, W) for a in entries]
        K, w2c = np.stack([c[0] for c in cams]), np.stack([c[1] for c in cams])
    tracks = {}
    if all(a.get("trajectories") for a in entries):
        import torch

        packs = [torch.load(base / a["trajectories"]["path"], map_location="cpu",
                            weights_only=True) for a in entries]
        t2d = np.stack([np.asarray(p["traj_2d"], dtype=np.float64)[:, :2] for p in packs], 1)
        tracks = dict(
            tracks_3d=np.stack([np.asarray(p["traj_3d_world"], np.float32) for p in packs], 1),
            tracks_2d=(t2d / [W, H]).astype(np.float32),
            visibility=np.stack([np.asarray(p["verts_inds_vis"]).astype(bool) for p in packs], 1),
        )
    return Clip(video=video, depth=depth, intrinsics=K, world_to_cam=w2c, name=name,
                source="dynamic_replica", meta={"split": split, "camera": camera}, **tracks)


def read_float16_png(path: Path) -> np.ndarray:
    """(H, W) float32 of a 16-bit png holding float16 bits (Dynamic Replica / CO3D depth)."""
    with Image.open(path) as im:
        raw = np.asarray(im).astype(np.uint16)
    return raw.view(np.float16).astype(np.float32)


def write_float16_png(path: str | Path, depth: np.ndarray) -> None:
    """Write depth as a 16-bit png holding float16 bits (the Dynamic Replica / CO3D format)."""
    bits = np.asarray(depth, dtype=np.float16).view(np.uint16)
    Image.fromarray(bits).save(path)


# ---------------------------------------------------------------------------- generic folder
def _load_matrix(path: Path) -> np.ndarray:
    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False).astype(np.float64)
    return np.loadtxt(path, dtype=np.float64, ndmin=2)


def _first(folder: Path, names: tuple[str, ...]) -> Path | None:
    return next((folder / n for n in names if (folder / n).is_file()), None)


def _folder_intrinsics(path: Path, T: int) -> np.ndarray:
    m = _load_matrix(path)
    if m.shape == (3, 3):
        return np.broadcast_to(m, (T, 3, 3)).copy()
    if m.shape == (T, 3, 3):
        return m
    if m.ndim == 2 and m.shape[1] == 4 and m.shape[0] in (1, T):
        K = np.stack([_k_matrix(*row) for row in m])
        return np.broadcast_to(K, (T, 3, 3)).copy()
    raise ValueError(f"{str(path)!r}: intrinsics must be (3,3), (T,3,3) or rows of "
                     f"'fx fy cx cy' (1 or T={T} rows), got shape {m.shape}")


def _folder_poses(path: Path, T: int) -> np.ndarray:
    m = _load_matrix(path)
    if m.ndim == 2 and m.shape[1] in (12, 16):
        m = m.reshape(m.shape[0], -1, 4)
    if m.shape not in ((T, 3, 4), (T, 4, 4)):
        raise ValueError(f"{str(path)!r}: poses must be T={T} rows of 12 or 16 numbers "
                         f"(row-major 3x4 / 4x4) or a (T,4,4) array, got shape {m.shape}")
    return _homogeneous(m)


def read_folder(folder: str | Path, depth_scale: float | None = None) -> Clip:
    """A generic layout (see docs/data.md):

    frames/            images, natural order (required)
    depth/             optional, one per frame: .npy float depth, or 16-bit .png with
                       depth = value / depth_scale (``depth_scale`` argument, else
                       depth_scale.txt, else 1000); 0 = invalid
    intrinsics.npy|.txt  optional: (3,3), (T,3,3), or text rows "fx fy cx cy" (1 or T rows)
    world_to_cam.npy|.txt  optional world->camera, (T,4,4) / T rows of 12 or 16 numbers
    cam_to_world.npy|.txt or poses.txt  optional camera->world, same shapes (inverted here)
    """
    folder = Path(folder)
    video = read_video(folder / "frames")
    T = video.shape[0]
    depth = None
    if (folder / "depth").is_dir():
        files = sorted((p for p in (folder / "depth").iterdir()
                        if p.suffix.lower() in (".npy", ".png")), key=lambda p: natural_key(p.name))
        if len(files) != T:
            raise ValueError(f"{str(folder)!r}: {len(files)} depth files for {T} frames")
        if depth_scale is None:
            scale_file = folder / "depth_scale.txt"
            depth_scale = (float(scale_file.read_text().split()[0]) if scale_file.is_file()
                           else 1000.0)
        depth = np.stack([np.load(p, allow_pickle=False).astype(np.float32) if p.suffix == ".npy"
                          else read_depth_png(p, depth_scale) for p in files])
    intrinsics = None
    k_path = _first(folder, ("intrinsics.npy", "intrinsics.txt"))
    if k_path is not None:
        intrinsics = _folder_intrinsics(k_path, T)
    world_to_cam = None
    w2c_path = _first(folder, ("world_to_cam.npy", "world_to_cam.txt"))
    c2w_path = _first(folder, ("cam_to_world.npy", "cam_to_world.txt", "poses.txt"))
    if w2c_path is not None and c2w_path is not None:
        raise ValueError(f"{str(folder)!r} holds both {w2c_path.name} and {c2w_path.name}")
    if w2c_path is not None:
        world_to_cam = _folder_poses(w2c_path, T)
    elif c2w_path is not None:
        world_to_cam = np.linalg.inv(_folder_poses(c2w_path, T))
    return Clip(video=video, depth=depth, intrinsics=intrinsics, world_to_cam=world_to_cam,
                name=folder.name, source="folder")
