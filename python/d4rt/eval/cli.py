"""``d4rt eval``: run one benchmark (``--benchmark``) and write ``<out>/<benchmark>.json``
and ``.md``, measure throughput (``--benchmark throughput``), or run the paper's suite
(``--suite paper``) and write ``paper_tables.md`` / ``.json``. Finished sequences' scores are
kept under ``<out>/cache/<benchmark>/<key>/``, one folder per model identity and options (the
maps' sampling included): a rerun resumes. ``<out>`` is claimed first
(``d4rt.io.folders.claim``): one run at a time.

Wire-up (the ``d4rt`` command)::

    sub = subparsers.add_parser("eval", help="evaluate on a benchmark")
    add_eval_arguments(sub)
    sub.set_defaults(func=run_eval)      # run_eval(args) -> exit status
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from d4rt.eval.answers import Answers
from d4rt.eval.baselines import oracle_reconstruction, static_baseline_reconstruction, static_tracks
from d4rt.eval.benchmarks import BENCHMARKS, ENCODER_GRID, BenchmarkSpec, DatasetNotFoundError, MethodMissingError
from d4rt.eval.loading import load_sequences
from d4rt.eval.resume import ScoreCache
from d4rt.eval.runners import run_benchmark
from d4rt.eval.suite import SUITES, run_suite
from d4rt.eval.tables import markdown_report, write_results
from d4rt.io import folders
from d4rt.pipeline.adaptive import DEFAULT_TOLERANCE, check_tolerance

STAND_INS = {"oracle": oracle_reconstruction, "baseline": static_baseline_reconstruction}
"""``--model`` names that are not models: answers made from the ground truth (a folder of
such a name is ``./oracle``)."""


def add_eval_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``d4rt eval`` options to ``parser`` and return it."""
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--benchmark", choices=[*sorted(BENCHMARKS), "throughput"],
                      help="which benchmark to run (training datasets of `d4rt data prepare` too; "
                           "'throughput': the paper's Table 3 (arXiv v2) on this device)")
    what.add_argument("--suite", choices=sorted(SUITES),
                      help="'paper': every benchmark of the paper's tables whose data is under --data")
    parser.add_argument("--root", default=None,
                        help="dataset root (not needed for 'synthetic'); run without it to "
                             "see the expected layout")
    parser.add_argument("--data", default=None,
                        help="--suite: the folder holding one folder per benchmark (docs/eval.md)")
    parser.add_argument("--model", default=None,
                        help="what d4rt.load_model takes (checkpoint folder, name, Hub id); default: the "
                             "embedded model; 'oracle' returns the ground truth (sanity check); "
                             "'baseline' the trivial constant-depth / static-camera / static-points guess "
                             "(./oracle, ./baseline: folders of those names)")
    parser.add_argument("--no-patch-model", default=None, metavar="PATH_OR_NAME",
                        help="the model built without the decoder's RGB patch (D4RTConfig(local_patch=False)) "
                             "that configuration ① of the high-resolution ablation (highres_no_patch) is "
                             "scored with, taken as --model is; without it ① is not run")
    parser.add_argument("--static-tracks", action="store_true",
                        help="hold every predicted track at its own query-frame point (the "
                             "'nothing moves' baseline from the model's start points)")
    parser.add_argument("--out", default="eval_results", help="output folder for JSON and .md")
    parser.add_argument("--max-clips", "--max-sequences", dest="max_clips", type=int, default=None,
                        help="evaluate only the first N sequences (of each benchmark; quick runs)")
    parser.add_argument("--all-sequences", action="store_true",
                        help="every sequence instead of the published selection (sintel_pose: MonST3R's 14; "
                             "bonn: the 5 of MonST3R; kitti_odometry: 00-10; sintel's depth takes every "
                             "sequence anyway)")
    parser.add_argument("--reference", default=None,
                        help="--suite: JSON of reference rows (schema in docs/eval.md): its 'D4RT (paper)' "
                             "row and each column's best value of the other rows (the best baseline) are printed "
                             "beside the model with the differences; default: every row of the paper's tables, "
                             "shipped with d4rt; "
                             "'none': no reference rows (./none for a file so named)")
    parser.add_argument("--throughput", action="store_true",
                        help="--suite: also measure the throughput table (the paper's Table 3, arXiv v2)")
    parser.add_argument("--max-tracks", type=int, default=1 << 20,
                        help="throughput: cap of the track-count search")
    parser.add_argument("--method", default=None, help="method name in the tables")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--separate-focals", action="store_true",
                        help="estimate fx and fy separately (d4rt.reconstruct(square_pixels=False))")
    parser.add_argument("--map-sampling", choices=("dense", "adaptive"), default="dense",
                        help="every map the run decodes (depth, points; the high-resolution configurations "
                             "too): dense decodes every pixel (default, the paper's protocol); adaptive a "
                             "coarse lattice refined where interpolating it would miss (d4rt.Options.map_sampling)")
    parser.add_argument("--map-tolerance", type=_tolerance, default=None,
                        help=f"adaptive maps: relative depth error allowed where interpolated, in (0, 1) "
                             f"(default {DEFAULT_TOLERANCE})")
    parser.add_argument("--device", default="auto",
                        help="auto (CUDA when available, else CPU), cpu, cuda or cuda:N")
    return parser


def _tolerance(text: str) -> float:
    """``--map-tolerance`` as Options validates it (argparse names the argument)."""
    try:
        return check_tolerance(float(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def map_options(args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`d4rt.Options` keywords of every map decode of the run ``args`` asks
    for: ``map_sampling``, and ``map_tolerance`` when adaptive (the default where not given)."""
    if args.map_sampling == "dense":
        return {"map_sampling": "dense"}
    return {"map_sampling": "adaptive",
            "map_tolerance": DEFAULT_TOLERANCE if args.map_tolerance is None else args.map_tolerance}


def maps_for(spec: BenchmarkSpec) -> tuple[str, ...]:
    """The maps a benchmark scores: depth for video depth, points for point clouds (none
    for a tracking-only benchmark: its clips are reconstructed without maps)."""
    return tuple(name for name, used in (("depth", spec.eval_depth), ("points", spec.eval_pointcloud))
                 if used)


def encoder_grid(image_size: int | None, height: int, width: int) -> tuple[int, int]:
    """The encoder's input grid ``image_size``² (configurations ① and ②), each side at most
    the video's ``height`` / ``width`` (a map grid is never larger than the video)."""
    if image_size is None:
        raise ValueError("decoding on the encoder's grid needs the model's input size (model.config.image_size)")
    return min(image_size, height), min(image_size, width)


def _model_clip_fn(model, device: str = "auto", square_pixels: bool = True,
                   outputs: tuple[str, ...] = ("depth", "points"),
                   decoding: Mapping[str, Any] | None = None) -> Callable[..., Any]:
    """``(clip, intrinsics=None) -> Answers`` of its video through the public API (imported
    on use): the reconstruction of its Scene, decoding only ``outputs`` (none: cameras
    only), how its maps were decoded (``Answers.maps``), and the Scene's tracks. Maps are
    decoded densely at the video's own resolution, where the benchmarks' ground truth is,
    unless ``decoding`` (Options keywords: a spec's ``patches`` / ``resolution``, the run's
    :func:`map_options`; resolution :data:`~d4rt.eval.benchmarks.ENCODER_GRID`: the
    model's :func:`encoder_grid`) says otherwise. ``model``: a loaded model, or what
    ``load_model`` takes; ``intrinsics`` (T,3,3) px per frame are given to the model when
    not None."""
    from d4rt.model import load_model
    from d4rt.pipeline import encode

    if model is None or isinstance(model, str | Path):
        model = load_model(model, device=device)
    options = {"resolution": "original", **(decoding or {}),
               **({"outputs": outputs} if outputs else {"maps": False})}

    def reconstruct(clip, intrinsics=None):
        video = np.asarray(clip.video)
        given = {} if intrinsics is None else {"intrinsics": intrinsics}
        if options["resolution"] == ENCODER_GRID:
            given["resolution"] = encoder_grid(getattr(model.config, "image_size", None), *video.shape[1:3])
        scene = encode(video, model, square_pixels=square_pixels, progress=False, **{**options, **given})
        rec = scene.reconstruct()
        return Answers.of(rec, scene.track, maps=_decoded_maps(scene) if outputs else None)

    return reconstruct


def _decoded_maps(scene) -> dict[str, Any]:
    """How a Scene's last maps were decoded: ``sampling``, ``tolerance`` (adaptive only) and
    the ``queries`` decoded."""
    adaptive = scene.options.map_sampling == "adaptive"
    return {"sampling": scene.options.map_sampling,
            **({"tolerance": scene.options.map_tolerance} if adaptive else {}), "queries": scene.map_queries}


def _load_method(name: str | None, device: str, no_patch: bool = False):
    """The stand-in called ``name``, else the model ``load_model`` gives for it; with
    ``no_patch``, a ValueError unless it is built without the RGB patch (``local_patch``
    False)."""
    if name in STAND_INS:
        return STAND_INS[name]
    from d4rt.model import load_model

    model = load_model(name, device=device)
    if no_patch and getattr(model.config, "local_patch", True) is not False:
        raise ValueError(f"--no-patch-model {name!r}: its config has local_patch=True; configuration ① needs a "
                         "model built with D4RTConfig(local_patch=False)")
    return model


def _method_fns(args: argparse.Namespace) -> Callable[[BenchmarkSpec], Callable[..., Any]]:
    """``spec -> (clip, intrinsics=None) -> Answers`` of ``args.model``, or of
    ``args.no_patch_model`` for a ``no_patch`` spec (each loaded once); a
    :class:`MethodMissingError` for such a spec when no ``--no-patch-model`` was given."""
    main = _load_method(args.model, args.device)
    no_patch = None if args.no_patch_model is None else _load_method(args.no_patch_model, args.device, no_patch=True)

    def for_spec(spec: BenchmarkSpec) -> Callable[..., Any]:
        method = no_patch if spec.no_patch else main
        if method is None:
            raise MethodMissingError("① not run: give --no-patch-model (a model built with "
                                     "D4RTConfig(local_patch=False))")
        if method in STAND_INS.values():
            return method
        return _model_clip_fn(method, args.device, not args.separate_focals, maps_for(spec),
                              {**spec.decoding, **map_options(args)})

    def held_still(spec: BenchmarkSpec) -> Callable[..., Any]:
        method = for_spec(spec)
        return lambda clip, **kw: static_tracks(method(clip, **kw))

    return held_still if args.static_tracks else for_spec


def _provenance(args: argparse.Namespace, spec: BenchmarkSpec) -> dict[str, Any]:
    """What a cached score of ``spec`` was made with: the identity of the model it is scored
    with (``--no-patch-model`` for a ``no_patch`` spec; a local one by its files:
    ``model_identity``) and the options (scores of other ones are kept apart)."""
    from d4rt.model.loading import model_identity

    name = args.no_patch_model if spec.no_patch else args.model
    model = name if name in STAND_INS else model_identity(name)
    return {"model": model, "static_tracks": args.static_tracks, "separate_focals": args.separate_focals,
            "all_sequences": args.all_sequences, **(map_options(args) if maps_for(spec) else {})}


def _method_name(args: argparse.Namespace) -> str:
    return args.method or (args.model or "d4rt") + (" static tracks" if args.static_tracks else "")


def _throughput(args: argparse.Namespace) -> dict[str, Any]:
    if args.model in STAND_INS:
        raise ValueError(f"throughput needs a model, not --model {args.model}")
    from d4rt.eval.throughput import measure_throughput

    return measure_throughput(args.model, args.device, max_tracks=args.max_tracks)


def run_eval(args: argparse.Namespace) -> int:
    """Run what ``args`` asks; returns 0 on success, 2 when data or an argument is wrong."""
    if args.max_clips is not None and args.max_clips < 1:
        print("error: --max-sequences must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out).resolve()
    for flag, root in (("--root", args.root), ("--data", args.data)):  # results read back as data
        if root is not None and Path(root).resolve() in (out, *out.parents):
            print(f"error: --out {args.out!r} is inside the data root ({flag} {root!r}): its results would be "
                  "read as data; write them elsewhere", file=sys.stderr)
            return 2
    for name in {args.model, args.no_patch_model} & set(STAND_INS):
        from d4rt.model.hub import warn_if_shadowed

        warn_if_shadowed(name, "d4rt eval's built-in stand-in (answers made from the ground truth)")
    if args.suite is not None:
        return _run_suite(args)
    if args.benchmark == "throughput":
        return _run_throughput(args)
    try:
        sequences = load_sequences(args.benchmark, args.root, max_clips=args.max_clips,
                                   all_sequences=args.all_sequences)
    except DatasetNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    spec = BENCHMARKS[args.benchmark]
    try:
        method = _method_fns(args)(spec)
    except MethodMissingError as exc:
        print(f"error: benchmark {spec.name!r}: {exc}", file=sys.stderr)
        return 2
    root = None if args.root is None else str(Path(args.root).resolve())
    with folders.claim(args.out):
        cache = ScoreCache(Path(args.out) / "cache" / spec.name,
                           {**_provenance(args, spec), "benchmark": spec.name, "root": root}, data_root=root)
        run = run_benchmark(sequences=sequences, reconstruct_clip_fn=method, spec=spec,
                            method=_method_name(args), cache=cache, progress=not args.no_progress).to_dict()
        json_path, md_path = write_results(run, args.out)
    print(markdown_report([run]))
    print(f"wrote {json_path} and {md_path}")
    return 0


def _run_throughput(args: argparse.Namespace) -> int:
    from d4rt.eval.throughput import throughput_markdown

    with folders.claim(args.out):
        try:
            result = _throughput(args)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        run = {"benchmark": "throughput", "method": _method_name(args), "summary": result}
        md = throughput_markdown(result, run["method"])
        json_path, md_path = write_results(run, args.out, markdown=md)
    print(md)
    print(f"wrote {json_path} and {md_path}")
    return 0


def _run_suite(args: argparse.Namespace) -> int:
    from d4rt.eval.paper_tables import PAPER_REFERENCE, check_row_names, read_reference

    if args.data is None or not Path(args.data).is_dir():
        print(f"error: --suite needs --data, the folder of benchmark folders (got {args.data!r}); "
              "see docs/eval.md", file=sys.stderr)
        return 2
    if args.throughput and args.model in STAND_INS:
        print(f"error: --throughput needs a model, not --model {args.model}", file=sys.stderr)
        return 2
    if args.reference == "":
        print("error: --reference needs a file, or 'none' for no reference rows", file=sys.stderr)
        return 2
    try:
        reference = None if args.reference == "none" else read_reference(args.reference or PAPER_REFERENCE)
    except (OSError, ValueError) as exc:
        print(f"error: --reference: {exc}", file=sys.stderr)
        return 2
    try:
        check_row_names(_method_name(args), reference)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with folders.claim(args.out):
        md_path, json_path = run_suite(
            args.suite, args.data, args.out, _method_fns(args), method=_method_name(args),
            provenance=lambda spec: _provenance(args, spec), max_sequences=args.max_clips,
            all_sequences=args.all_sequences,
            reference=reference, throughput=(lambda: _throughput(args)) if args.throughput else None,
            progress=not args.no_progress)
    print(md_path.read_text())
    print(f"wrote {md_path} and {json_path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry: ``python -m d4rt.eval.cli --benchmark ...``."""
    parser = add_eval_arguments(argparse.ArgumentParser(prog="d4rt eval"))
    return run_eval(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
