"""How close the maps' time estimate is to the time they take, on real videos.

For each video (native resolution, the default map grid): encode, fit the cameras (the
decoder's cold start, as in ``d4rt reconstruct``), then decode the maps and compare the
estimate printed a few batches in (``d4rt: maps ... about N s``) with the decode's time.

    PYTHONPATH=python python benchmarks/estimate.py --max-frames 40 ../shared/data/videos/*.mp4
    PYTHONPATH=python python benchmarks/estimate.py --model opend4rt-48 video.mp4
    PYTHONPATH=python python benchmarks/estimate.py --map-sampling adaptive --max-frames 8 video.mp4
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import time
import warnings

import d4rt
from d4rt.weights import EmbeddedModelWarning


def measure(video: str, model, max_frames: int | None, map_sampling: str = "dense") -> tuple[float, float, int]:
    """(estimated s, actual s, queries decoded) of the maps of ``video`` (its first
    ``max_frames``), every pixel decoded or adaptive (``map_sampling``)."""
    scene = d4rt.encode(video, model, max_frames=max_frames, map_sampling=map_sampling)
    scene.cameras()
    captured = io.StringIO()
    start = time.perf_counter()
    with contextlib.redirect_stderr(captured):
        scene.maps()
    took = time.perf_counter() - start
    found = re.search(r"M (?:adaptive )?queries(?: \(dense: [\d.]+ M\))?, about (\d+) s at", captured.getvalue())
    if found is None:
        raise RuntimeError(f"{video}: no estimate printed (a decode shorter than the probe?)")
    return float(found.group(1)), took, scene.map_queries


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("videos", nargs="+")
    parser.add_argument("--max-frames", type=int, default=None, help="read at most this many frames")
    parser.add_argument("--model", default=None, help="what d4rt.load_model takes (default: the embedded model)")
    parser.add_argument("--map-sampling", default="dense", choices=("dense", "adaptive"))
    args = parser.parse_args()
    warnings.simplefilter("ignore", EmbeddedModelWarning)
    model = d4rt.load_model(args.model)
    print(f"{'video':<28} {'queries':>9} {'estimate s':>10} {'actual s':>9} {'estimate/actual':>16}")
    for video in args.videos:
        estimate, took, queries = measure(video, model, args.max_frames, args.map_sampling)
        print(f"{video:<28} {queries:>9,} {estimate:>10.0f} {took:>9.1f} {estimate / took:>16.2f}", flush=True)


if __name__ == "__main__":
    main()
