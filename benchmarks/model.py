"""Benchmark of the D4RT network on this machine's CPU (random weights).

Encoder ms per clip and decoder queries/s, fp32 vs bf16 autocast, cached vs uncached
keys/values; every figure also as achieved FLOP/s and as a fraction of the matmul
throughput measured in the same run (same dtype).

    PYTHONPATH=python python benchmarks/model.py --quick          # ~2-3 minutes
    PYTHONPATH=python python benchmarks/model.py --presets base --batches 1024,16384
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from d4rt.model import D4RT, D4RTConfig
from d4rt.model.flops import flops_per_clip, flops_per_query
from d4rt.types import Queries


def matmul_flops(dtype: torch.dtype, n: int = 2048, seconds: float = 1.0) -> float:
    """Best-of FLOP/s of an n×n by n×n matmul in ``dtype``."""
    g = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=g).to(dtype)
    b = torch.randn(n, n, generator=g).to(dtype)
    a @ b
    best, end = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < end:
        t = time.perf_counter()
        a @ b
        best = max(best, 2 * n**3 / (time.perf_counter() - t))
    return best


def timed(fn, repeats: int, warm=None) -> float:
    """Best wall time of ``repeats`` calls (after one warm-up call of ``warm``, default
    ``fn``: a smaller input pays for kernel set-up and weight casts too)."""
    (warm or fn)()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def random_queries(m: int, frames: int, seed: int = 0) -> Queries:
    g = torch.Generator().manual_seed(seed)
    t = [torch.randint(0, frames, (m,), generator=g) for _ in range(3)]
    return Queries(torch.rand(m, 2, generator=g), *t)


DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


def measure_peak(seconds: float = 1.0) -> dict[str, float]:
    return {k: matmul_flops(v, seconds=seconds) for k, v in DTYPES.items()}


def bench_preset(name, frames_list, batches, uncached_batches, repeats, rows):
    """Measure one preset. The machine is shared and its speed drifts, so every figure is
    divided by the matmul throughput of its dtype measured right before it."""
    peak = measure_peak(0.3)
    torch.manual_seed(0)
    model = D4RT(D4RTConfig.preset(name)).eval()
    cfg = model.config
    print(
        f"\n== {name}: encoder {model.num_parameters('encoder') / 1e6:.1f} M, decoder "
        f"{model.num_parameters('decoder') / 1e6:.1f} M params, input {cfg.image_size}²; "
        f"matmul fp32 {peak['fp32'] / 1e9:.0f}, bf16 {peak['bf16'] / 1e9:.0f} GFLOP/s"
    )
    g = torch.Generator().manual_seed(1)
    scene = None
    for frames in frames_list:
        frames = min(frames, cfg.max_frames)
        video = torch.randint(0, 256, (frames, 256, 256, 3), generator=g, dtype=torch.uint8)
        for dtype, autocast in (("fp32", False), ("bf16", True)):
            peak[dtype] = matmul_flops(DTYPES[dtype], seconds=0.3)
            sec = timed(lambda v=video, a=autocast: model.encode(v, autocast=a), repeats)
            flops = flops_per_clip(cfg, frames) / sec
            rows.append(
                dict(
                    preset=name,
                    part="encoder",
                    frames=frames,
                    dtype=dtype,
                    ms=sec * 1e3,
                    flops=flops,
                    frac=flops / peak[dtype],
                    peak=peak[dtype],
                )
            )
            print(
                f"encoder  T={frames:2d} {dtype}: {sec * 1e3:8.1f} ms/clip "
                f"{flops / 1e9:7.1f} GFLOP/s = {flops / peak[dtype]:.0%} of matmul "
                f"({peak[dtype] / 1e9:.0f})"
            )
        if scene is None:
            scene = model.encode(video)
    memory = scene.F.shape[1]
    for batch in batches:
        q = random_queries(batch, scene.num_frames)
        for dtype, autocast in (("fp32", False), ("bf16", True)):
            for cache in (True, False):
                if not cache and batch not in uncached_batches:
                    continue
                peak[dtype] = matmul_flops(DTYPES[dtype], seconds=0.3)
                sec = timed(
                    lambda q=q, a=autocast, c=cache, n=batch: model.decode(
                        scene, q, batch_size=n, autocast=a, cache=c
                    ),
                    repeats,
                )
                flops = flops_per_query(cfg, memory) * batch / sec
                if not cache:  # count the recomputed keys/values too
                    flops += 4 * memory * cfg.dec_dim**2 * cfg.dec_depth / sec
                kind = "cached" if cache else "uncached"
                rows.append(
                    dict(
                        preset=name,
                        part="decoder",
                        batch=batch,
                        dtype=dtype,
                        kv=kind,
                        qps=batch / sec,
                        flops=flops,
                        frac=flops / peak[dtype],
                        peak=peak[dtype],
                        memory_tokens=memory,
                    )
                )
                print(
                    f"decoder  M={batch:6d} {dtype} {kind:8s}: {batch / sec:9.0f} q/s "
                    f"{flops / 1e9:7.1f} GFLOP/s = {flops / peak[dtype]:.0%} of matmul "
                    f"({peak[dtype] / 1e9:.0f})"
                )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer sizes (a few minutes)")
    p.add_argument("--presets", default="tiny,small,base")
    p.add_argument("--frames", default=None, help="clip lengths, default 16,48 (quick: 16)")
    p.add_argument("--batches", default=None, help="decoder batch sizes")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None, help="write the rows to this file")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    frames = [int(x) for x in (args.frames or ("16" if args.quick else "16,48")).split(",")]
    batches = [
        int(x)
        for x in (args.batches or ("1024,8192" if args.quick else "1024,4096,16384,65536")).split(
            ","
        )
    ]
    uncached = {min(batches), max(batches)} if not args.quick else {min(batches)}
    repeats = 1 if args.quick else 2
    rows: list[dict] = []
    for name in args.presets.split(","):
        bench_preset(name, frames, batches, uncached, repeats, rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
