"""The ``d4rt`` command."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HEIGHTxWIDTH, e.g. 96x128, got {text!r}") from None
    return h, w


def _points(text: str) -> np.ndarray:
    """'t,x,y;t,x,y' or a path to a .npy (N,3) / .csv / .txt file of t,x,y rows."""
    path = Path(text)
    if path.suffix in {".npy", ".csv", ".txt"}:
        if not path.is_file():
            raise argparse.ArgumentTypeError(f"points file {path} does not exist")
        return np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",", ndmin=2)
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


def _add_reconstruct_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", help="video file (mp4, ...) or folder of frames")
    p.add_argument("--model", help="checkpoint folder (default: the embedded model)")
    p.add_argument("--resolution", type=_size, help="output grid HxW of the maps (default: original)")
    p.add_argument("--reference", type=int, default=0, help="frame whose camera is the world (default 0)")
    p.add_argument("--chunk-length", type=_positive, help="frames per chunk for long videos (default: the model's)")
    p.add_argument("--overlap", type=_positive, help="frames shared by consecutive chunks (default: chunk/4)")
    p.add_argument("--stride", type=_positive, default=1, help="read every n-th frame")
    p.add_argument("--max-frames", type=_positive, help="read at most this many frames")
    p.add_argument("--batch-size", type=_positive, help="queries per decoder batch")
    p.add_argument("--fp32", action="store_true", help="disable bf16 autocast")
    p.add_argument("--robust-cameras", action="store_true", help="Huber IRLS pose fits")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _reconstruct(args, points=None):
    """Read the video, check ``points`` (N,3) against it, then reconstruct."""
    from d4rt.io.video import as_video
    from d4rt.pipeline import reconstruct
    from d4rt.pipeline.tracking import validate_points_txy

    video = as_video(args.video, stride=args.stride, max_frames=args.max_frames)
    if points is not None:
        validate_points_txy(points, *video.shape[:3])
    model = None
    if args.model:
        from d4rt.model import D4RT

        model = D4RT.from_pretrained(args.model).eval()
    rec = reconstruct(video, model, resolution=args.resolution, reference=args.reference,
                      chunk_length=args.chunk_length, overlap=args.overlap, batch_size=args.batch_size,
                      autocast=not args.fp32, robust_cameras=args.robust_cameras, progress=not args.quiet)
    return video, rec


def grid_points(num_frames: int, height: int, width: int, n: int = 16, t: int = 0) -> np.ndarray:
    """(n*n, 3) (t, x, y) query points on a regular grid of frame t."""
    ys = (np.arange(n) + 0.5) * height / n
    xs = (np.arange(n) + 0.5) * width / n
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    return np.stack([np.full(n * n, t), xx.ravel(), yy.ravel()], -1)


def cmd_reconstruct(args) -> int:
    from d4rt.io.outputs import write_outputs

    video, rec = _reconstruct(args)
    tracks = rec.track(grid_points(*video.shape[:3], n=args.track_grid))
    written = write_outputs(args.output, rec, video, tracks)
    print(f"wrote {len(written)} outputs to {args.output}")
    return 0


def cmd_track(args) -> int:
    from d4rt.io.export import save_tracks
    from d4rt.io.video import to_uint8
    from d4rt.viz import draw_tracks, write_mp4

    if args.points is None and not args.all:
        raise ValueError("give --points 't,x,y;...' (or a points file) or --all")
    video, rec = _reconstruct(args, points=args.points)
    out = Path(args.output)
    if args.all:
        dense = rec.track_all(args.grid, progress=not args.quiet)
        tracks = dense.tracks
        stats = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in dense.stats.items())
        print(f"dense tracking: {stats}")
    else:
        tracks = rec.track(args.points)
    save_tracks(tracks, out / "tracks.npz")
    if not args.all:  # dense tracks: millions of rows, npz only
        save_tracks(tracks, out / "tracks.csv")
        write_mp4(out / "tracks.mp4", draw_tracks(to_uint8(video), tracks.uv_px, tracks.visibility))
    print(f"wrote {len(tracks.queries)} tracks to {out}")
    return 0


def cmd_export(args) -> int:
    from d4rt.io.export import confident_points, load_reconstruction, write_colmap, write_ply

    rec = load_reconstruction(Path(args.output) / "reconstruction.npz")
    target = Path(args.to) if args.to else Path(args.output)
    if args.format == "ply":
        points, colors, conf = confident_points(rec, min_confidence=args.min_confidence,
                                                quantile=args.quantile)
        path = write_ply(target / "points.ply" if target.suffix != ".ply" else target, points, colors, conf)
    else:
        path = write_colmap(target / "colmap" if not args.to else target, rec)
    print(f"wrote {path}")
    return 0


def cmd_view(args) -> int:
    from d4rt.viz.viewer import view

    path = view(args.output, save=args.save, web=args.web, web_port=args.port, grpc_port=args.grpc_port)
    if path is not None:
        print(f"wrote {path}")
    return 0


def cmd_demo(args) -> int:
    from d4rt.demo import run_demo

    model = None
    if args.model:
        from d4rt.model import D4RT

        model = D4RT.from_pretrained(args.model).eval()
    run_demo(args.output, model=model, clip_index=args.clip, progress=not args.quiet)
    return 0


def cmd_train(args) -> int:
    from d4rt.train import train

    print(f"final model: {train(args.config, progress=not args.quiet)}")
    return 0


def cmd_data_prepare(args) -> int:
    from d4rt.data.prepare import prepare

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

    p = sub.add_parser("reconstruct", help="cameras, depth, points and tracks of a video -> OUT folder")
    _add_reconstruct_options(p)
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--track-grid", type=_positive, default=16, help="track an NxN grid of frame-0 points")
    p.set_defaults(func=cmd_reconstruct)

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
    p.add_argument("--format", choices=["ply", "colmap"], required=True)
    p.add_argument("--to", help="destination (default: inside the folder)")
    p.add_argument("--min-confidence", type=float, help="ply: keep points at least this confident")
    p.add_argument("--quantile", type=float, default=0.2, help="ply: drop this least-confident fraction")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("view", help='3D viewer (rerun) of a reconstruction folder; pip install "d4rt[viewer]"')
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
    p.add_argument("--model", help="checkpoint folder (default: the embedded model)")
    p.add_argument("--clip", type=int, default=0, help="which clip of the synthetic test split")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("train", help="train a model from a JSON config (resumes a killed run); "
                       "several processes: torchrun --nproc_per_node=N -m d4rt.train CONFIG")
    p.add_argument("config", help="training config (JSON), e.g. configs/default_tiny.json")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    from d4rt.data.datasets import DATASETS

    p = sub.add_parser("data", help="dataset tools")
    data_sub = p.add_subparsers(dest="data_command", required=True, metavar="DATA_COMMAND")
    p = data_sub.add_parser("prepare", help="cut a dataset (official layout) into clip folders for training; "
                            "resumable, parallel")
    p.add_argument("name", choices=sorted(DATASETS), help="dataset (layouts in docs/data.md)")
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

    from d4rt.eval.cli import add_eval_arguments, run_eval

    p = sub.add_parser("eval", help="evaluate a model on a benchmark (JSON + Markdown tables)")
    add_eval_arguments(p)
    p.set_defaults(func=run_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, OSError, ImportError) as error:  # bad input or setup; else a bug: traceback
        print(f"d4rt: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("d4rt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
