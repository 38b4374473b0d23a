"""Interactive 3D viewer of a reconstruction with rerun (``pip install "d4rt-recon[viewer]"``).

Everything is logged on the sequence timeline ``frame`` (0..T-1). The world is the camera of
the reference frame, OpenCV axes (x right, y down, z forward = rerun's RDF). Entities:

    world                  ViewCoordinates RDF                                  (static)
    world/camera_path      LineStrips3D through every camera centre             (static)
    world/points           Points3D: the frame's confident world points, coloured
    world/camera           Transform3D: camera -> world of the frame (rec.cam_to_world)
    world/camera/image     Pinhole + Image: the video frame (or rec.colors on the map grid)
    world/camera/depth     Pinhole + DepthImage: the depth map on the map grid (meter = 1 unit)
    world/tracks/points    Points3D: the tracks visible at the frame, one colour per track
    world/tracks/trails    LineStrips3D: each visible track's unbroken visible run, at most
                           ``trail_length`` frames back
"""

from __future__ import annotations

import colorsys
import os
import shutil
import sys
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np

from d4rt.atomic import atomic_path
from d4rt.confidence import QUANTILE, confidence_threshold
from d4rt.extras import require
from d4rt.geometry import invert_rigid
from d4rt.io.video import as_video
from d4rt.outputs import read_outputs
from d4rt.pixels import to_uint8


def _rerun():
    return require("rerun", "viewer", "the 3D viewer")


def blueprint():
    """The default layout: a 3D view of the world (without the depth maps' own point clouds, the
    world points already show them in colour) beside the frame and its depth map."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial3DView(name="world", origin="/world", contents=["+ /world/**", "- /world/camera/depth/**"]),
        rrb.Vertical(rrb.Spatial2DView(name="frame", origin="/world/camera/image"),
                     rrb.Spatial2DView(name="depth", origin="/world/camera/depth")),
        column_shares=[3, 1]))


def confident_mask(rec, quantile: float = QUANTILE) -> np.ndarray:
    """(T,h,w) bool: finite points at or above the ``quantile`` of all confidences (all
    finite points when the map is flat, :func:`d4rt.confidence.confidence_threshold`)."""
    keep = np.isfinite(rec.points).all(-1)
    threshold = confidence_threshold(rec.confidence, quantile, name="confidence_quantile")
    return keep if threshold is None else keep & (rec.confidence >= threshold)


def track_colors(n: int) -> np.ndarray:
    """(n,3) uint8 distinct colours, hues spaced by the golden ratio."""
    rgb = [colorsys.hsv_to_rgb(i * 0.618033988749895 % 1.0, 0.8, 1.0) for i in range(n)]
    return np.round(np.reshape(rgb, (n, 3)) * 255).astype(np.uint8)


def visible_runs(visible: np.ndarray) -> np.ndarray:
    """(N,T) int: how many consecutive frames, ending at each frame, a track has been visible."""
    runs = np.zeros(visible.shape, np.int64)
    for t in range(visible.shape[1]):
        runs[:, t] = (runs[:, t - 1] + 1 if t else 1) * visible[:, t]
    return runs


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _world_tracks(tracks, rec) -> np.ndarray:
    """(N,T,3) world points of the tracks (from points_cam and the cameras when absent)."""
    points = tracks.points_world
    if points is None:
        c2w = rec.cam_to_world
        points = np.einsum("tij,ntj->nti", c2w[:, :3, :3], tracks.points_cam) + c2w[None, :, :3, 3]
    points = np.asarray(points, np.float64)
    if points.ndim != 3 or points.shape[1:] != (rec.num_frames, 3):
        raise ValueError(f"tracks must be (N, {rec.num_frames}, 3) for this reconstruction, got {points.shape}")
    if tracks.visibility.shape != points.shape[:2]:
        raise ValueError(f"tracks.visibility must be {points.shape[:2]}, got {tracks.visibility.shape}")
    return points


def _pinhole(rr, k: np.ndarray, video_size: tuple[int, int], shape: tuple[int, int]):
    """Pinhole of intrinsics ``k`` (pixels of the video_size frame) rescaled to an image of ``shape``."""
    (h, w), (height, width) = shape, video_size
    scaled = k * np.array([[w / width], [h / height], [1.0]])
    return rr.Pinhole(image_from_camera=scaled, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF)


def _spawn_viewer(stream, port: int) -> None:
    """Spawn the native viewer, finding the ``rerun`` executable beside this Python when its
    environment is not activated (not on PATH)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise OSError("no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset): "
                           "use --web (browser on localhost) or --save FILE.rrd")
    here, path = str(Path(sys.executable).parent), os.environ.get("PATH")
    if shutil.which("rerun") is None and shutil.which("rerun", path=here):
        os.environ["PATH"] = os.pathsep.join(p for p in (here, path) if p)
    try:
        stream.spawn(port=port, default_blueprint=blueprint())
    finally:
        if path is None:
            os.environ.pop("PATH", None)
        else:
            os.environ["PATH"] = path


def log_reconstruction(rec, tracks=None, *, video=None, max_points_per_frame: int = 100_000,
                       confidence_quantile: float = QUANTILE, trail_length: int = 10,
                       visibility_threshold: float = 0.5, seed: int = 0, recording=None, first_frame: int = 0,
                       camera_path: np.ndarray | None = None) -> None:
    """Log a Reconstruction (and optional Tracks) to ``recording`` (default: rerun's current one).

    video: (T,H,W,3) original frames shown under each camera (default: rec.colors on the map
    grid). Per frame at most ``max_points_per_frame`` confident points are logged (a subset
    drawn with ``seed`` when there are more); points below the ``confidence_quantile`` of all
    confidences are dropped. A track is drawn where visibility > ``visibility_threshold``.
    """

    rr = _rerun()
    max_points = _positive_int(max_points_per_frame, "max_points_per_frame")
    trail_length = _positive_int(trail_length, "trail_length")
    num_frames = rec.num_frames
    if video is not None:
        video = to_uint8(as_video(video))
        if len(video) != num_frames:
            raise ValueError(f"video has {len(video)} frames, the reconstruction {num_frames}")
    keep = confident_mask(rec, confidence_quantile)
    if tracks is not None:
        track_points = _world_tracks(tracks, rec)
        visible = (tracks.visibility > visibility_threshold) & np.isfinite(track_points).all(-1)
        runs = np.minimum(visible_runs(visible), trail_length)
        colors = track_colors(len(track_points))
    rng = np.random.default_rng(seed)
    c2w = rec.cam_to_world

    def log(path, entity, **kwargs):
        rr.log(path, entity, recording=recording, **kwargs)

    log("world", rr.ViewCoordinates.RDF, static=True)
    if camera_path is None:
        log("world/camera_path", rr.LineStrips3D([c2w[:, :3, 3]]), static=True)
    else:
        rr.set_time("frame", sequence=first_frame, recording=recording)
        log("world/camera_path", rr.LineStrips3D([camera_path]))
    grid = rec.depth.shape[1:3]
    for t in range(num_frames):
        rr.set_time("frame", sequence=first_frame + t, recording=recording)
        index = np.flatnonzero(keep[t])
        if len(index) > max_points:
            index = np.sort(rng.choice(index, max_points, replace=False))
        log("world/points", rr.Points3D(rec.points[t].reshape(-1, 3)[index],
                                        colors=rec.colors[t].reshape(-1, 3)[index]))
        log("world/camera", rr.Transform3D(translation=c2w[t, :3, 3], mat3x3=c2w[t, :3, :3]))
        image = rec.colors[t] if video is None else video[t]
        log("world/camera/image", _pinhole(rr, rec.intrinsics[t], rec.video_size, image.shape[:2]))
        log("world/camera/image", rr.Image(image))
        log("world/camera/depth", _pinhole(rr, rec.intrinsics[t], rec.video_size, grid))
        depth = np.where(np.isfinite(rec.depth[t]), rec.depth[t], 0.0).astype(np.float32)
        log("world/camera/depth", rr.DepthImage(depth, meter=1.0))
        if tracks is not None:
            shown = visible[:, t]
            log("world/tracks/points", rr.Points3D(track_points[shown, t], colors=colors[shown],
                                                   radii=rr.Radius.ui_points(5.0)))
            trailing = np.flatnonzero(runs[:, t] >= 2)
            strips = [track_points[i, t - runs[i, t] + 1:t + 1] for i in trailing]
            log("world/tracks/trails", rr.LineStrips3D(strips, colors=colors[trailing],
                                                       radii=rr.Radius.ui_points(2.0)))


def save_rrd(source, path: str | Path, *, tracks=None, video=None, **options) -> Path:
    """Write the viewer recording of ``source`` (an output folder of ``d4rt reconstruct`` or a
    Reconstruction) to the rerun file ``path`` (.rrd). A folder's tracks.npz is used unless
    ``tracks`` is given; ``options`` go to :func:`log_reconstruction`."""

    rr = _rerun()
    path = Path(path)
    if path.suffix != ".rrd":
        raise ValueError(f"path must end in .rrd, got {path.name}")
    if isinstance(source, (str, Path)):

        source, saved_tracks = read_outputs(source)
        tracks = saved_tracks if tracks is None else tracks
    with atomic_path(path) as tmp:
        stream = rr.RecordingStream("d4rt")
        stream.save(tmp, default_blueprint=blueprint())
        log_reconstruction(source, tracks, video=video, recording=stream, **options)
        stream.flush()
        stream.disconnect()
    return path


def log_stream_step(step, recording, camera_path: list) -> None:
    """Log one :class:`~d4rt.pipeline.stream.StreamStep` to ``recording``: its frames at their
    stream frame numbers, its given points' tracks, and the camera path so far
    (``camera_path``: the centres of the steps before, extended here; a loop closure's
    correction replaces the earlier ones by the corrected centres)."""
    if step.correction is not None:
        camera_path[:] = list(invert_rigid(step.correction.world_to_cam)[:, :3, 3])
    camera_path.extend(step.reconstruction.cam_to_world[:, :3, 3])
    log_reconstruction(step.reconstruction, None if step.tracks is None else step.tracks.tracks,
                       recording=recording, first_frame=int(step.frames[0]), camera_path=np.array(camera_path))


def open_recording(web: bool = False, web_port: int = 9090, grpc_port: int = 9876):
    """A rerun recording shown live: in rerun's web viewer on localhost (``web``: page on
    ``web_port``, data on ``grpc_port``) or a spawned native viewer."""
    rr = _rerun()
    stream = rr.RecordingStream("d4rt")
    if web:
        data_url = stream.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint())
        rr.serve_web_viewer(web_port=web_port, open_browser=True, connect_to=data_url)
        print(f"d4rt: web viewer on http://localhost:{web_port}/?url={quote(data_url, safe='')} (Ctrl-C to stop)",
              flush=True)
    else:
        _spawn_viewer(stream, grpc_port)
    return stream


def view(out_dir: str | Path, *, save: str | Path | None = None, web: bool = False,
         web_port: int = 9090, grpc_port: int = 9876, **options) -> Path | None:
    """Show an output folder of ``d4rt reconstruct``: write it to the .rrd file ``save``, or serve
    rerun's bundled web viewer on localhost (``web``: page on ``web_port``, data on ``grpc_port``;
    blocks until Ctrl-C), or spawn the native viewer (default). Returns the .rrd path when saving."""
    if save is not None and web:
        raise ValueError("give either save (an .rrd file) or web, not both")
    _rerun()
    if save is not None:
        return save_rrd(out_dir, save, **options)

    rec, tracks = read_outputs(out_dir)
    stream = open_recording(web, web_port, grpc_port)
    log_reconstruction(rec, tracks, recording=stream, **options)
    stream.flush()
    if web:
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return None
