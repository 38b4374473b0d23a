"""The ``d4rt`` command."""

from __future__ import annotations

import argparse
import sys
import warnings
import zipfile
from pathlib import Path

import numpy as np

from d4rt.confidence import QUANTILE, filter_record
from d4rt.extras import install_hint
from d4rt.model.loading import load_model, model_identity


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH, e.g. 96x128, got {text!r}") from None
    return h, w


def _resolution(text: str):
    """'original' or HEIGHTxWIDTH."""
    return "original" if text == "original" else _size(text)


def _outputs(text: str) -> tuple[str, ...]:
    from d4rt.pipeline.maps import check_outputs

    try:
        return check_outputs([n.strip() for n in text.split(",") if n.strip()])
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_device_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", default="auto",
                   help="auto (CUDA when available, else CPU), cpu, cuda or cuda:N (default auto)")


#: the suffixes of files of numbers (--points, --intrinsics): a .npy array, or text rows
NUMBER_FILES = (".npy", ".csv", ".txt")


def _number_file(text: str, what: str, expected: str) -> np.ndarray | None:
    """The array in the file ``text`` names — a plain .npy array (never unpickled), or text
    rows of numbers separated by commas or whitespace — or None when ``text`` names no file
    (none exists and its suffix is not one of NUMBER_FILES). ArgumentTypeError naming the
    ``what`` file and the ``expected`` content for anything else (missing, an .npz archive,
    pickled objects, not numbers)."""
    path = Path(text)
    if not path.is_file():
        if path.suffix in NUMBER_FILES:
            raise argparse.ArgumentTypeError(f"{what} file {path} does not exist")
        return None
    try:
        if path.suffix != ".npy":
            return np.loadtxt(path.read_text().replace(",", " ").splitlines(), ndmin=2)
        values = np.load(path, allow_pickle=False)
        if not isinstance(values, np.ndarray):  # np.load opens any zip, .npy or not, as an .npz archive
            values.close()
            raise ValueError("an .npz archive, not a .npy array")
        return values
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        if "pickle" in reason:  # numpy's words invite unpickling it: a file d4rt did not write, never
            reason = "pickled objects, which d4rt never unpickles"
        raise argparse.ArgumentTypeError(f"{what} file {path}: expected {expected} ({reason})") from None


def _points(text: str) -> np.ndarray:
    """'t,x,y;t,x,y' or a path to a .npy (N,3) / .csv / .txt file of t,x,y rows (separated
    by commas or whitespace)."""
    values = _number_file(text, "points", "rows of t,x,y numbers")
    if values is not None:
        return values
    try:
        return np.array([[float(v) for v in p.split(",")] for p in text.split(";") if p.strip()])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 't,x,y;t,x,y' or a points file, got {text!r}") from None


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _intrinsics(text: str):
    """--intrinsics: "fx,fy,cx,cy" (pixels, every frame), or a .npy / text file of (T,3,3)
    or (T,4) / one K per frame (text: 4 or 9 numbers a row), as checked rows; the ranges
    need the video (:func:`d4rt.pipeline.intrinsics.given_matrices`)."""
    from d4rt.pipeline.intrinsics import check_intrinsics

    expected = "a (T,3,3) or (T,4) array of per-frame K, or text rows of 4 or 9 numbers"
    values = _number_file(text, "intrinsics", expected)
    try:
        if values is None:
            values = [float(v) for v in text.split(",")]
        elif values.ndim == 2 and values.shape[1] == 9:
            values = values.reshape(-1, 3, 3)
        return check_intrinsics(values)
    except ValueError as err:
        if Path(text).is_file():
            raise argparse.ArgumentTypeError(f"intrinsics file {text}: {err}") from None
        raise argparse.ArgumentTypeError(f"expected fx,fy,cx,cy (pixels) or a file of per-frame K, got {text!r} "
                                         f"({err})") from None


MODEL_HELP = ("checkpoint folder, OpenD4RT checkpoint, known name (d4rt weights list) or Hub repo id "
              "org/name (default: the embedded model)")


def _add_reconstruct_options(p: argparse.ArgumentParser, many: bool = False, source: str | None = None) -> None:
    if source:
        p.add_argument("video", metavar="SOURCE", help=source)
    elif many:
        p.add_argument("video", nargs="+", help="video file (mp4, ...) or folder of frames; several videos, "
                       "folders of videos or .txt lists of them: one folder per video in OUT")
    else:
        p.add_argument("video", help="video file (mp4, ...) or folder of frames")
    p.add_argument("--model", help=MODEL_HELP)
    p.add_argument("--resolution", type=_resolution,
                   help="grid of the maps: HxW, or 'original' for every pixel of the video "
                        "(default: the video's aspect, long side twice the model's input size)")
    p.add_argument("--outputs", type=_outputs, default=None,
                   help="maps to decode, comma-separated from depth,confidence,normals,points,motion "
                        "(default: depth,confidence,points; motion: probability that each pixel moves)")
    p.add_argument("--map-sampling", choices=("dense", "adaptive"), default="dense",
                   help="dense decodes every pixel of the maps (default); adaptive decodes a coarse grid and "
                        "refines only at edges, interpolating the rest: the same maps at a fraction of the queries")
    p.add_argument("--map-tolerance", type=float,
                   help="adaptive maps: relative depth error allowed where interpolated, in (0, 1) (default 0.002)")
    add_device_option(p)
    p.add_argument("--reference", type=int, default=0, help="frame whose camera is the world (default 0)")
    p.add_argument("--chunk-length", type=_positive, help="frames per chunk for long videos (default: the model's)")
    p.add_argument("--overlap", type=_positive, help="frames shared by consecutive chunks (default: chunk/4)")
    p.add_argument("--stride", type=_positive, default=1, help="read every n-th frame")
    p.add_argument("--max-frames", type=_positive, help="read at most this many frames")
    p.add_argument("--batch-size", type=_positive, help="queries per decoder batch")
    p.add_argument("--fp32", action="store_true", help="float32 (the same as --precision fp32)")
    p.add_argument("--precision", choices=("auto", "fp32", "bf16", "int8"),
                   help="fp32, bf16 autocast or int8 (torchao: the int8 extra); auto (default): the fastest within "
                        "1%% depth and 0.1° poses of fp32 on this machine (fp32 without fast bf16/int8 hardware)")
    p.add_argument("--robust-cameras", action="store_true", help="Huber IRLS pose fits")
    p.add_argument("--static-points", action="store_true",
                   help="camera fits and chunk alignment drop points that move (weights times 1 - motion probability)")
    p.add_argument("--loop-closure", action="store_true",
                   help="long videos: find revisits between non-adjacent chunks and optimise the chunk "
                        "alignment over a pose graph (report in the metadata: loop_closure)")
    p.add_argument("--separate-focals", action="store_true",
                   help="estimate and fit fx and fy separately, lens fits too (default: one focal length, "
                        "square pixels)")
    p.add_argument("--intrinsics", type=_intrinsics,
                   help="known intrinsics in pixels: fx,fy,cx,cy for every frame, or a .npy/.txt file of one K "
                        "per frame read (T×3×3 or T×4); cx in [0, W], cy in [0, H], fx, fy in [0.05, 100] × "
                        "max(W, H); cameras keep them, points and tracks use them")
    p.add_argument("--camera-model", choices=("pinhole", "opencv", "fisheye"), default="pinhole",
                   help="camera model fitted: pinhole (default), opencv (k1, k2, p1, p2) or fisheye "
                        "(OPENCV_FISHEYE k1..k4); the COLMAP export writes it")
    p.add_argument("--lens", choices=("shared", "per_frame"), default="shared",
                   help="with --camera-model opencv/fisheye: one lens for the whole video (shared, default) or "
                        "one per frame (per_frame, for zooming videos)")
    p.add_argument("--patches", choices=("original", "input"),
                   help="decoder RGB patches from the original frames (high-resolution decoding) or the "
                        "encoder's resized input (default: the model's own setting)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _video_model(args, device):
    """The model of ``--model`` for a user's video; the embedded demo model says what it is
    (as for ``model=None`` in the API: ``given_model``); its precision is chosen by ``encode``."""
    from d4rt.pipeline.reconstruct import given_model

    return given_model(args.model, device)


def reconstruct_options(args, maps: bool = True):
    """The :class:`d4rt.Options` of the ``d4rt reconstruct`` / ``d4rt track`` flags (validated;
    no device: the model stays where ``--device`` loaded it)."""
    from d4rt.pipeline.options import Options

    return Options(resolution=args.resolution, **({"outputs": args.outputs} if args.outputs else {}), maps=maps,
                   map_sampling=args.map_sampling,
                   **({} if args.map_tolerance is None else {"map_tolerance": args.map_tolerance}),
                   reference=args.reference, chunk_length=args.chunk_length, overlap=args.overlap,
                   stride=args.stride, max_frames=args.max_frames, batch_size=args.batch_size,
                   autocast=False if args.fp32 else None, precision=args.precision,
                   robust_cameras=args.robust_cameras,
                   static_points=args.static_points, loop_closure=args.loop_closure,
                   square_pixels=not args.separate_focals, intrinsics=args.intrinsics, patches=args.patches,
                   camera_model=args.camera_model, lens=args.lens, progress=not args.quiet)


def _encode(args, options, video_path, points=None, model=None):
    """(video, its Scene): the video read with ``options``, and ``points`` (N,3) and the
    known intrinsics checked against it, before the model (``model``, or that of ``--model``) is loaded."""
    from dataclasses import replace

    from d4rt.io.video import as_video
    from d4rt.pipeline import encode
    from d4rt.pipeline.intrinsics import given_matrices
    from d4rt.pipeline.tracking import validate_points_txy

    video = as_video(video_path, stride=options.stride, max_frames=options.max_frames)
    if points is not None:
        validate_points_txy(points, *video.shape[:3])
    given_matrices(options.intrinsics, *video.shape[:3])
    if model is None:
        model = _video_model(args, args.device)
    scene = encode(video, model, options=replace(options, stride=1, max_frames=None))  # frames read
    if options.progress:  # as the maps' time estimate: not under --quiet (an error stays one line)
        print(scene.precision.line(), file=sys.stderr)
    return video, scene


def grid_points(num_frames: int, height: int, width: int, n: int = 16, t: int = 0) -> np.ndarray:
    """(n*n, 3) (t, x, y) query points on a regular grid of frame t."""
    ys = (np.arange(n) + 0.5) * height / n
    xs = (np.arange(n) + 0.5) * width / n
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    return np.stack([np.full(n * n, t), xx.ravel(), yy.ravel()], -1)


#: the options of `d4rt reconstruct` that change its result (recorded with it; --device,
#: --batch-size and --quiet do not)
RESULT_OPTIONS = ("model", "resolution", "outputs", "map_sampling", "map_tolerance", "reference", "chunk_length",
                  "overlap", "stride", "max_frames", "fp32", "precision", "robust_cameras", "static_points",
                  "loop_closure", "separate_focals", "intrinsics", "camera_model", "lens", "patches",
                  "track_grid", "depth_float16")


def result_options(args) -> dict:
    """The options of ``args`` that change a reconstruction, as JSON values."""
    def json_value(v):
        return [json_value(x) for x in v] if isinstance(v, tuple) else v

    return {name: json_value(getattr(args, name)) for name in RESULT_OPTIONS if hasattr(args, name)}


def reconstruct_to(args, video_path, output, model=None, record=None, *, options) -> dict:
    """Reconstruct one video with ``options`` and write every output (and a grid of tracks)
    into ``output``, with ``record`` (what it was made from; default: ``video_path`` and
    ``args``) in its reconstruction.npz."""
    from d4rt.io import provenance
    from d4rt.outputs import check_outputs, write_outputs

    check_outputs(output)  # a file of the user's in the way: refused before any model work
    video, scene = _encode(args, options, video_path, model=model)
    rec = scene.reconstruct()
    if record is None:  # one video: recorded like each of many (d4rt.batch.run), a local model by its files
        record = provenance.record(video_path, {**result_options(args), "model": model_identity(args.model)})
    rec.metadata = rec.metadata | record
    tracks = scene.track(grid_points(*video.shape[:3], n=args.track_grid))
    return write_outputs(output, rec, video, tracks,
                         depth_dtype="float16" if args.depth_float16 else "float32")


def cmd_reconstruct(args) -> int:
    from d4rt import batch
    from d4rt.io import folders

    options = reconstruct_options(args)
    if not batch.is_many(args.video):
        with folders.claim(args.output):
            written = reconstruct_to(args, args.video[0], args.output, options=options)
        print(f"wrote {len(written)} outputs to {args.output}")
        return 0
    outcomes = batch.run(args.video, args.output, lambda device: _video_model(args, device),
                         lambda video, folder, model, record: reconstruct_to(args, video, folder, model, record,
                                                                             options=options),
                         options=result_options(args), progress=not args.quiet)
    if batch.world()[0] == 0:
        print((Path(args.output) / "summary.txt").read_text(), end="")
    return int(any(o.status == "failed" for o in outcomes))


def cmd_stream(args) -> int:
    """``d4rt stream SOURCE -o OUT``: each chunk's outputs written as it is done (d4rt.stream_outputs)."""
    from d4rt.io import folders
    from d4rt.io.sources import is_live
    from d4rt.pipeline.stream import stream
    from d4rt.stream_outputs import SPOOL, AlreadyComplete, StreamWriter

    options = reconstruct_options(args)
    record = {"source": str(args.video), "live": is_live(args.video, args.realtime),
              "options": result_options(args) | {"points": None if args.points is None else args.points.tolist(),
                                                 "dense": args.dense, "model": model_identity(args.model)}}
    with folders.claim(args.output):
        try:
            writer = StreamWriter(args.output, record)
        except AlreadyComplete as done:
            print(f"d4rt: {done}")
            return 0
        steps = stream(args.video, _video_model(args, args.device), points=args.points, dense=args.dense,
                       follow=args.follow, timeout=args.timeout, realtime=args.realtime or None, fps=args.fps,
                       max_lag=args.max_lag, resume=writer.resume, spool=Path(args.output) / SPOOL, options=options)
        recording, path = (_live_view(args) if args.view else None), []
        for step in steps:
            writer.write(step, steps.state())
            _show_step(step, args, recording, path)
        writer.finish()
    print(f"wrote {writer.frames} frames in {writer.chunks} chunks to {args.output}")
    return 0


def _show_step(step, args, recording, path: list) -> None:
    """One step of ``d4rt stream``: logged to the live viewer (the camera path so far in
    ``path``), said on stderr."""
    if recording is not None:
        from d4rt.viewer import log_stream_step

        log_stream_step(step, recording, path)
    if args.quiet:
        return
    latency = step.done - step.arrived
    print(f"d4rt: chunk {step.chunk}: frames {step.frames[0]}-{step.frames[-1]}, latency "
          f"{latency.min():.1f}-{latency.max():.1f} s", file=sys.stderr, flush=True)
    if step.correction is not None:
        report = step.correction.report
        loops = ", ".join(f"{i}-{j}" for i, j in (loop["chunks"] for loop in report["loops"]))
        print(f"d4rt: chunk {step.chunk} closed a loop (chunks {loops}): frames 0-{len(step.correction.frames) - 1} "
              f"corrected, up to {report['correction']['max_rotation_deg']:.2f}° "
              f"(corrections/correction_{step.chunk:05d}.npz)", file=sys.stderr, flush=True)


def _live_view(args):
    from d4rt.viewer import open_recording

    return open_recording(web=args.web)


def cmd_weights(args) -> int:
    from d4rt.model import hub

    if args.action == "download":
        if not args.name:
            raise ValueError("weights download needs NAME: a known name (d4rt weights list) or a Hub repo id")
        from d4rt.model.loading import local_files

        print(f"{args.name}: ready in {local_files(args.name, args.revision).path}")
        return 0
    try:
        hub.hub()
        state = hub.cache_state
    except ImportError:
        state = lambda release: f"unknown ({install_hint('hub')})"  # noqa: E731
    print(f"{'name':12s} {'frames':>6s} {'download':>9s}  {'repository/folder':68s} cached")
    for r in hub.RELEASES.values():
        print(f"{r.name:12s} {r.frames:6d} {f'~{r.download_gb:g} GB':>9s}  {r.repo_id + '/' + r.folder:68s} "
              f"{state(r)}")
    return 0


def cmd_track(args) -> int:
    from d4rt.io import folders

    if args.points is None and not args.all:
        raise ValueError("give --points 't,x,y;...' (or a points file) or --all")
    options = reconstruct_options(args, maps=False)  # tracks need no maps
    with folders.claim(args.output) as out:
        return _track_to(args, options, out)


def _track_to(args, options, out: Path) -> int:
    from d4rt.outputs import MAX_CSV_ROWS, TRACK_FILES, check_outputs, write_tracks

    check_outputs(out, TRACK_FILES)
    video, scene = _encode(args, options, args.video, points=args.points)
    if args.all:
        dense = scene.track_all(args.grid, progress=not args.quiet)
        tracks = dense.tracks
        stats = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in dense.stats.items())
        print(f"dense tracking: {stats}")
    else:
        tracks = scene.track(args.points)
    written = write_tracks(out, tracks, video)
    if "tracks_csv" not in written:
        print(f"tracks.csv skipped: {tracks.visibility.size:,} rows (tracks x frames) > {MAX_CSV_ROWS:,}; "
              "tracks.npz holds every track")
    print(f"wrote {len(tracks.queries)} tracks to {out}: {', '.join(p.name for p in written.values())}")
    return 0


#: where `d4rt export --format F` writes inside the folder when --to is not given
EXPORT_TARGETS = {"ply": "points.ply", "colmap": "colmap", "nerfstudio": "nerfstudio", "gsplat": "gsplat",
                  "glb": "scene.glb"}


def export_target(fmt: str, to: str | None, folder: str | Path) -> Path:
    """Where ``d4rt export --format fmt --to to`` of ``folder`` writes. A one-file format (ply,
    glb) given a folder (an existing one, or a name without a suffix) writes its default name
    inside it; another suffix is an error, not a file of the user's overwritten."""
    default = Path(folder) / EXPORT_TARGETS[fmt]
    if to is None:
        return default
    target = Path(to)
    suffix = Path(EXPORT_TARGETS[fmt]).suffix
    if not suffix:
        return target
    if target.is_dir() or not target.suffix:
        return target / default.name
    if target.suffix.lower() != suffix:
        raise ValueError(f"--to {to}: a {fmt} export is a {suffix} file (or a folder to write {default.name} "
                         f"in), not a {target.suffix} file")
    return target


def cmd_export(args) -> int:
    from d4rt.atomic import recorded_in
    from d4rt.io.export import confident_points, load_reconstruction, write_colmap, write_ply
    from d4rt.io.glb import write_glb
    from d4rt.io.gsplat import write_gsplat
    from d4rt.io.nerfstudio import write_nerfstudio

    rec = load_reconstruction(Path(args.output) / "reconstruction.npz")
    target = export_target(args.format, args.to, args.output)
    if args.min_confidence is None and rec.confidence is not None:
        filter_record(rec.confidence, args.quantile, "the export")  # says so when it is flat
    confidence = {"min_confidence": args.min_confidence, "quantile": args.quantile}
    points = {} if args.max_points is None else {"max_points": args.max_points}
    if args.format == "ply":
        with recorded_in(target.parent):
            path = write_ply(target, *confident_points(rec, **confidence, **points))
    elif args.format == "colmap":
        with recorded_in(target):  # the model's files beside any frames already there
            path = write_colmap(target, rec, **confidence, **points)
    elif args.format == "glb":
        with recorded_in(target.parent):
            path = write_glb(target, rec, **confidence, **points, frustum_size=args.frustum_size)
    elif args.format == "gsplat":
        path = write_gsplat(target, rec, _source_video(args, rec), **confidence, **points)
    else:
        path = write_nerfstudio(target, rec, _source_video(args, rec), depth=not args.no_depth, **confidence,
                                **points)
    print(f"wrote {path}")
    return 0


def _source_video(args, rec) -> np.ndarray:
    """The frames ``rec`` was reconstructed from: ``--video``, else the source its metadata
    records (refused when it is gone or changed), read with the recorded --stride/--max-frames."""
    from d4rt.io import provenance
    from d4rt.io.video import as_video

    source = (rec.metadata or {}).get("source") or {}
    path = args.video or source.get("path")
    if path is None:
        raise ValueError(f"--format {args.format} writes the frames: the reconstruction records no source video; "
                         "give it with --video PATH")
    if args.video is None and (not Path(path).exists() or provenance.source_record(path) != source):
        raise ValueError(f"--format {args.format} writes the frames, but {path}, the video the reconstruction was "
                         "made from, is gone or changed; give it with --video PATH")
    options = (rec.metadata or {}).get("options") or {}
    return as_video(path, stride=options.get("stride") or 1, max_frames=options.get("max_frames"))


def cmd_view(args) -> int:
    from d4rt.viewer import view

    path = view(args.output, save=args.save, web=args.web, web_port=args.port, grpc_port=args.grpc_port)
    if path is not None:
        print(f"wrote {path}")
    return 0


def cmd_demo(args) -> int:
    from d4rt.demo import run_demo
    from d4rt.io import folders

    with folders.claim(args.output):
        run_demo(args.output, model=load_model(args.model, device=args.device), clip_index=args.clip,
                 progress=not args.quiet, figure=args.figure)
    return 0


def cmd_train(args) -> int:
    from d4rt.train import train

    print(f"final model: {train(args.config, progress=not args.quiet)}")
    return 0


def cmd_data_prepare(args) -> int:
    from d4rt.data.datasets.prepare import prepare

    count = prepare(args.name, args.root, args.out, frames=args.frames, stride=args.stride, hop=args.hop,
                    workers=args.workers, sequences=args.sequences, progress=not args.quiet)
    print(f"wrote {count} clips to {args.out}")
    return 0


def cmd_convert(args) -> int:
    from d4rt.model import convert_opend4rt

    path = convert_opend4rt(args.src, args.dst, config_path=args.config)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="d4rt", description="D4RT: 4D reconstruction from one video.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("reconstruct", help="cameras, depth, points and tracks of a video -> OUT folder "
                       "(several videos: one folder each; torchrun --nproc_per_node=N -m d4rt reconstruct ...)")
    _add_reconstruct_options(p, many=True)
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--track-grid", type=_positive, default=16, help="track an NxN grid of frame-0 points")
    p.add_argument("--depth-float16", action="store_true",
                   help="store depth in reconstruction.npz as float16 (half the size)")
    p.set_defaults(func=cmd_reconstruct)

    p = sub.add_parser("stream", help="live video: cameras, depth and tracks chunk by chunk while a video arrives "
                       "(a file or folder still being written, an RTSP/HTTP URL, a camera) -> OUT folder")
    _add_reconstruct_options(p, source="video file, folder of frames, or a URL / device ffmpeg opens "
                                       "(rtsp://..., http://..., /dev/video0)")
    p.add_argument("-o", "--output", required=True, help="output folder, written chunk by chunk")
    p.add_argument("--points", type=_points, help="points to track, 't,x,y;t,x,y' (t: frame of the stream) or "
                   "a .npy/.csv file of rows")
    p.add_argument("--dense", type=_size, help="track every pixel of an HxW grid (Algorithm 1, chunk by chunk)")
    p.add_argument("--follow", action="store_true",
                   help="the file or folder is still being written: wait for new frames (a folder ends at a file "
                        "named END, both after --timeout seconds without a new frame)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds without a new frame that end --follow "
                   "(default 10)")
    p.add_argument("--realtime", action="store_true",
                   help="read a file at its own frame rate, as if live (URLs and devices always are)")
    p.add_argument("--fps", type=float, help="resample an ffmpeg source to this frame rate")
    p.add_argument("--max-lag", type=_positive, help="real-time sources: frames that may wait; beyond, the "
                   "oldest are dropped (default: one chunk)")
    p.add_argument("--view", action="store_true", help="show the scene growing live in the rerun viewer")
    p.add_argument("--web", action="store_true", help="with --view: rerun's web viewer on localhost")
    p.set_defaults(func=cmd_stream)

    p = sub.add_parser("track", help="3D tracks of given points, or of every pixel (--all)")
    _add_reconstruct_options(p)
    p.add_argument("-o", "--output", required=True, help="output folder")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--points", type=_points, help="'t,x,y;t,x,y' pixels, or a .npy/.csv file of rows")
    which.add_argument("--all", action="store_true", help="dense tracking of every pixel (Algorithm 1)")
    p.add_argument("--grid", type=_size, help="grid HxW for --all (default: the map resolution)")
    p.set_defaults(func=cmd_track)

    p = sub.add_parser("export", help="re-export a reconstruction folder in another format")
    p.add_argument("output", help="folder written by `d4rt reconstruct`")
    p.add_argument("--format", choices=list(EXPORT_TARGETS), required=True,
                   help="ply: point cloud; colmap: COLMAP text model; nerfstudio: transforms.json + images "
                        "(+ depth, point cloud) for ns-train; gsplat: images/ + sparse/0/ for 3DGS or gsplat; "
                        "glb: points + camera frusta for a browser")
    p.add_argument("--to", help="destination (default: inside the folder: "
                   + ", ".join(f"{k} -> {v}" for k, v in EXPORT_TARGETS.items()) + ")")
    p.add_argument("--min-confidence", type=float, help="keep points at least this confident")
    p.add_argument("--quantile", type=float, default=QUANTILE,
                   help="drop this least-confident fraction of the points (none when the confidence map is flat)")
    p.add_argument("--max-points", type=_positive,
                   help="at most this many points, a random subset (default: all for ply; colmap and gsplat "
                        "200000, glb 500000, nerfstudio 1000000)")
    p.add_argument("--video", help="nerfstudio, gsplat: the video the reconstruction was made from (default: "
                   "the path it records)")
    p.add_argument("--no-depth", action="store_true", help="nerfstudio: no depth files")
    p.add_argument("--frustum-size", type=float, help="glb: camera frustum depth in scene units "
                   "(default: a tenth of the points' median distance)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("view", help=f"3D viewer (rerun) of a reconstruction folder; {install_hint('viewer')}")
    p.add_argument("output", help="folder written by `d4rt reconstruct`")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--save", metavar="FILE.rrd", help="write a rerun recording instead of showing it")
    mode.add_argument("--web", action="store_true", help="serve the web viewer on localhost (offline)")
    p.add_argument("--port", type=int, default=9090, help="web viewer page port (default 9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="port the viewer reads the data from (default 9876)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("demo", help="the main job: reconstruct a synthetic test clip, write every output, "
                       "print accuracy against ground truth")
    p.add_argument("-o", "--output", default="d4rt_demo", help="output folder (default d4rt_demo)")
    p.add_argument("--model", help=MODEL_HELP)
    p.add_argument("--clip", type=int, default=0, help="which clip of the synthetic test split")
    p.add_argument("--figure", metavar="PNG", help="also write a one-picture summary there "
                   "(input | depth | tracks | cameras; the README's docs/images/demo.png)")
    add_device_option(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("train", help="train a model from a JSON config (resumes a killed run); "
                       "several processes: torchrun --nproc_per_node=N -m d4rt.train CONFIG")
    p.add_argument("config", help="training config (JSON), e.g. configs/default_tiny.json")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    from d4rt.data.datasets import DATASETS, NOT_READ

    p = sub.add_parser("data", help="dataset tools")
    data_sub = p.add_subparsers(dest="data_command", required=True, metavar="DATA_COMMAND")
    p = data_sub.add_parser("prepare", help="cut a dataset (official layout) into clip folders for training; "
                            "resumable, parallel")
    p.add_argument("name", choices=sorted(DATASETS) + sorted(NOT_READ),
                   help="dataset (layouts in docs/data.md; those without a reader say why)")
    p.add_argument("root", help="the dataset's root folder as downloaded")
    p.add_argument("out", help="output folder of clips (a 'clips' source root)")
    p.add_argument("--frames", type=_positive, default=48, help="frames per clip (default 48)")
    p.add_argument("--stride", type=_positive, default=1, help="take every STRIDE-th frame (default 1)")
    p.add_argument("--hop", type=_positive, help="frames between clip starts (default: frames*stride)")
    p.add_argument("--workers", type=_positive, default=1, help="processes (default 1)")
    p.add_argument("--sequences", nargs="+", help="only these sequences (default: all)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_data_prepare)

    p = sub.add_parser("convert", help="convert a foreign checkpoint to d4rt's format")
    p.add_argument("format", choices=["opend4rt"], help="source format")
    p.add_argument("src", help="OpenD4RT checkpoint (.pth/.pt/.safetensors)")
    p.add_argument("dst", help="output folder (model.safetensors + config.json)")
    p.add_argument("--config", help="OpenD4RT model.yaml/JSON (default: found beside SRC)")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("weights", help="known released weights: list them, or download one ahead of time")
    p.add_argument("action", choices=["list", "download"])
    p.add_argument("name", nargs="?", help="download: a known name (see list) or Hub repo id")
    p.add_argument("--revision", help="download: Hub branch, tag or commit (default: main)")
    p.set_defaults(func=cmd_weights)

    from d4rt.eval.cli import add_eval_arguments, run_eval

    p = sub.add_parser("eval", help="evaluate a model on a benchmark (JSON + Markdown tables)")
    add_eval_arguments(p)
    p.set_defaults(func=run_eval)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one ``d4rt: warning:`` line on stderr, without the source location."""
    print(f"d4rt: warning: {message}", file=file or sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args.func(args) or 0)
    except (ValueError, TypeError, OSError, ImportError) as error:  # bad input or setup; else a bug: traceback
        print(f"d4rt: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("d4rt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
