"""Live video (``d4rt.stream``) on this machine: per-frame latency and sustained frames/s of
the embedded model at its default grid and at 72x128 on a real video, and the memory curve
over a long synthetic stream (peak RSS after 100 frames vs after all of them); with
``--loop-closure N``, the cost of loop closure on N frames of the video (the same stream with
and without it, in the same run).

    PYTHONPATH=python python benchmarks/stream.py [--video V] [--frames 40] [--long 1000]
        [--loop-closure 60 --loop-resolution 36x64]

A frame's latency is the time from its arrival to its step's answers (the source is read
as fast as compute takes it, so this is one chunk of waiting plus the chunk's compute when
frames come faster than compute; a real-time source adds its own pacing).
"""

from __future__ import annotations

import argparse
import resource
import time
import warnings
from pathlib import Path

import numpy as np

import d4rt
from d4rt.weights import EmbeddedModelWarning

VIDEOS = Path(__file__).resolve().parents[2] / "shared" / "data" / "videos"


def rss_mb() -> float:
    """Resident memory now, MB (Linux /proc)."""
    with open("/proc/self/status") as f:
        kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    return kb / 1024


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def latency(model, video: Path, frames: int, resolution) -> None:
    start = time.monotonic()
    lat, count = [], 0
    for step in d4rt.stream(video, model, resolution=resolution, max_frames=frames, progress=False):
        lat.extend(step.done - step.arrived)
        count += len(step.frames)
    total = time.monotonic() - start
    grid = step.reconstruction.grid
    print(f"{video.name} {step.reconstruction.video_size[1]}x{step.reconstruction.video_size[0]}, grid "
          f"{grid[0]}x{grid[1]}: {count} frames in {total:.1f} s = {count / total:.2f} frames/s sustained; "
          f"latency median {np.median(lat):.1f} s, max {np.max(lat):.1f} s; peak RSS {peak_mb():.0f} MB")


def loop_closure_cost(model, video: Path, frames: int, resolution) -> None:
    """The stream of ``frames`` frames of ``video`` without and with loop closure."""
    import tempfile

    for closing in (False, True):
        with tempfile.TemporaryDirectory() as spool:
            start, found, before = time.monotonic(), [], peak_mb()
            steps = list(d4rt.stream(video, model, resolution=resolution, max_frames=frames, loop_closure=closing,
                                     spool=spool if closing else None, progress=False))
            total = time.monotonic() - start
            spooled = sum(f.stat().st_size for f in Path(spool).glob("*.npy")) / 1e6
        found = [s for s in steps if s.correction is not None]
        print(f"{video.name} {frames} frames, {len(steps)} chunks, grid {resolution}, loop_closure={closing}: "
              f"{total:.1f} s, peak RSS {max(before, peak_mb()):.0f} MB, spool {spooled:.0f} MB, "
              f"corrections {[(s.chunk, [lp['chunks'] for lp in s.correction.report['loops']]) for s in found]}")


def moving_frames(n: int, size=(96, 160), seed: int = 0):
    """``n`` frames of a texture panning by 1 px a frame, made one at a time (nothing kept)."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (size[0], size[1] * 4, 3)).astype(np.uint8)
    for t in range(n):
        x = t % (3 * size[1])
        yield base[:, x:x + size[1]]


def memory_curve(model, frames: int) -> None:
    marks, start, done = {}, time.monotonic(), 0
    points = np.array([[0, 40.0, 30.0], [0, 100.0, 60.0]])
    for step in d4rt.stream(moving_frames(frames), model, resolution=(18, 32), points=points, dense=(6, 10),
                            progress=False):
        done += len(step.frames)
        marks[done] = (rss_mb(), time.monotonic() - start)
    print(f"memory over {frames} synthetic frames (96x160, maps 18x32, 2 tracked points, dense 6x10):")
    done = sorted(marks)
    for before, n in zip([0] + done, done):
        if before == 0 or n // 100 != before // 100 or n == done[-1]:  # the first step after each hundred
            print(f"  after {n:5d} frames: RSS {marks[n][0]:.0f} MB, {marks[n][1]:.0f} s")
    early = max(m for n, (m, _) in marks.items() if n <= 100)
    late = max(m for m, _ in marks.values())
    print(f"  peak RSS over the first 100 frames {early:.0f} MB, over all {late:.0f} MB: "
          f"{100 * (late / early - 1):+.1f}%")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--video", type=Path, default=VIDEOS / "pstudio.mp4")
    p.add_argument("--frames", type=int, default=40, help="frames of the video streamed per grid")
    p.add_argument("--long", type=int, default=1000, help="frames of the synthetic stream for the memory curve")
    p.add_argument("--skip-latency", action="store_true")
    p.add_argument("--skip-memory", action="store_true")
    p.add_argument("--loop-closure", type=int, default=0, help="frames of the video streamed with/without loops")
    p.add_argument("--loop-resolution", default="36x64")
    args = p.parse_args()
    warnings.simplefilter("ignore", EmbeddedModelWarning)
    model = d4rt.load_model(None, device="cpu")
    if not args.skip_latency:
        for resolution in (None, (72, 128)):
            latency(model, args.video, args.frames, resolution)
    if args.loop_closure:
        h, w = (int(v) for v in args.loop_resolution.split("x"))
        loop_closure_cost(model, args.video, args.loop_closure, (h, w))
    if not args.skip_memory:
        memory_curve(model, args.long)


if __name__ == "__main__":
    main()
