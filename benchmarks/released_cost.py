"""CPU cost of a model of the released OpenD4RT size (1.16 B parameters, their config) with
random weights: encode a 16- and a 48-frame 256² clip and decode a batch of queries, bf16
autocast, one thread by default. Numbers feed the README's "Real results" section.

    PYTHONPATH=python python benchmarks/released_cost.py [--threads 1] [--queries 4096]
"""

from __future__ import annotations

import argparse
import time

import torch

from d4rt.model import D4RT
from d4rt.model.opend4rt import config_from_opend4rt
from d4rt.types import Queries

RELEASED_48 = {"model": {
    "input": {"clip_frames": 48, "image_size": [256, 256], "use_aspect_ratio_token": True},
    "encoder": {"num_layers": 40, "hidden_dim": 1408, "num_heads": 16, "mlp_ratio": 4.3636363636,
                "max_tokens": 6144},
    "decoder": {"num_layers": 8, "hidden_dim": 1280, "num_heads": 16, "mlp_ratio": 3.5},
    "query_embedding": {"uv_num_bands": 8, "local_rgb_patch": {"patch_size": 9}}}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--queries", type=int, default=4096)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = D4RT(config_from_opend4rt(RELEASED_48)).eval()
    print(f"parameters: {model.num_parameters() / 1e9:.3f} B")
    for frames in (16, 48):
        video = torch.randint(0, 256, (frames, 480, 640, 3), dtype=torch.uint8)
        start = time.perf_counter()
        scene = model.encode(video, autocast=True)
        encode_s = time.perf_counter() - start
        n = args.queries
        q = Queries(torch.rand(n, 2), torch.randint(0, frames, (n,)), torch.randint(0, frames, (n,)),
                    torch.zeros(n, dtype=torch.long))
        start = time.perf_counter()
        model.decode(scene, q, batch_size=n, autocast=True)
        decode_s = time.perf_counter() - start
        print(f"{frames} frames: encode {encode_s:.1f} s, decode {n / decode_s:,.0f} queries/s")


if __name__ == "__main__":
    main()
