"""Training data pipeline: clips/s the batch stream alone can feed, and the share of a CPU
training step spent waiting for data, with ``workers`` = 0 vs N.

    PYTHONPATH=python python benchmarks/data_pipeline.py [--workers 2] [--steps 6]

Uses depth-only clip folders (memory-mapped) made from synthetic scenes, so nothing is
generated while timing.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from d4rt.data import Clip, SyntheticConfig, generate
from d4rt.train import TrainConfig, Trainer
from d4rt.train.data import TrainStream


def make_clips(root: Path, count: int) -> None:
    cfg = SyntheticConfig(num_frames=24, height=96, width=128, num_tracks=0)
    for seed in range(count):
        c = generate(cfg, seed)
        Clip(video=c.video, depth=c.depth, intrinsics=c.intrinsics, world_to_cam=c.world_to_cam,
             name=str(seed)).save_dir(root / f"clip{seed}")


def config(root: Path, out: Path, workers: int, steps: int) -> TrainConfig:
    return TrainConfig(model={"preset": "tiny"}, data=[{"kind": "clips", "root": str(root)}],
                       out=str(out), steps=steps, batch_size=8, view_frames=16, view_size=(96, 128),
                       queries={"num_queries": 1024}, checkpoint_every=10_000, log_every=1,
                       warmup_steps=1, workers=workers, threads=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=6)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "clips"
        make_clips(root, 2)
        for workers in (0, args.workers):
            cfg = config(root, Path(tmp) / f"run{workers}", workers, args.steps)
            stream = TrainStream(cfg)
            start = time.perf_counter()
            for _ in stream.batches(range(args.steps)):
                pass
            feed = args.steps * cfg.batch_size / (time.perf_counter() - start)
            Trainer(cfg).fit(progress=False)
            log = [json.loads(x) for x in (Path(cfg.out) / "metrics.jsonl").read_text().splitlines()][1:]
            data_s = np.mean([m["data_s"] for m in log])
            step_s = np.mean([m["step_s"] for m in log])
            print(f"workers={workers}: pipeline alone {feed:.2f} clips/s; training step {step_s:.2f} s, "
                  f"waiting for data {data_s:.3f} s ({100 * data_s / step_s:.0f} %)")


if __name__ == "__main__":
    main()
