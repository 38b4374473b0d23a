"""Training throughput on this machine: optimizer steps of a preset on one fixed batch of
training views, fp32 vs bf16 autocast (data loading excluded; it is measured separately in
benchmarks/data.py).

    PYTHONPATH=python python benchmarks/train.py                    # the default config
    PYTHONPATH=python python benchmarks/train.py --config configs/default_tiny.json --steps 10
"""

from __future__ import annotations

import argparse
import time
from contextlib import nullcontext

import torch

from d4rt.train import TrainConfig
from d4rt.train.data import TrainStream
from d4rt.train.losses import d4rt_loss
from d4rt.train.trainer import build_model, parameter_groups


def steps_per_second(model, batch, bf16: bool, steps: int) -> float:
    optimizer = torch.optim.AdamW(parameter_groups(model, 0.03), lr=1e-4)
    amp = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()

    def step():
        with amp:
            pred = model(batch.video, batch.queries, batch.aspect)
        loss, _ = d4rt_loss(pred, batch.sup)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optimizer.step()

    step()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="configs/default_tiny.json")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = TrainConfig.load(args.config)
    cfg.data = [{**cfg.data[0], "pool": 2}]
    batch = TrainStream(cfg).batch(0)
    clips, queries = cfg.batch_size, cfg.batch_size * cfg.queries.num_queries
    print("| preset | batch | precision | steps/s | clips/s | queries/s |\n|---|---|---|---|---|---|")
    for bf16 in (False, True):
        torch.manual_seed(0)
        model = build_model(cfg.model).train()
        rate = steps_per_second(model, batch, bf16, args.steps)
        print(f"| {cfg.model.get('preset')} | {clips} x {cfg.queries.num_queries} q, {cfg.view_frames}x"
              f"{cfg.view_size[0]}x{cfg.view_size[1]} | {'bf16' if bf16 else 'fp32'} | {rate:.2f} | "
              f"{rate * clips:.1f} | {rate * queries:,.0f} |")


if __name__ == "__main__":
    main()
