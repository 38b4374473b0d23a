"""The fastest kernels on this machine: the encoder and decoder of the embedded model and of
the ``base`` and ``giant`` presets (random weights) in every precision path, with the error
of each against fp32, and what ``precision="auto"`` picks here.

Paths: fp32; bf16 (autocast); int8 — d4rt's ``precision="int8"``: torchao int8 dynamic
activations x int8 weights in the encoder's and decoder's linear layers
(``d4rt.model.quantize``); int8-wo — torchao int8 weight-only (float matmuls), for
comparison. Each figure is also a fraction of its path's matmul peak measured right before
it: a 2048→2048 Linear on 2048 rows run as the path runs its layers (fp32, bf16 autocast,
quantized the same way: the library's own int8 matmul).

Errors vs fp32: the embedded model reconstructs the first frames of a real video
(``d4rt.reconstruct``: mean relative depth error, largest camera rotation error, and the
gate of ``precision="auto"``: depth <= 1 %, poses <= 0.1°); the random-weight presets give
the raw decoder's error (mean relative error of P_z and of |P|).

    PYTHONPATH=python python benchmarks/kernels.py                      # ~10-20 min on 2 cores
    PYTHONPATH=python python benchmarks/kernels.py --presets embedded,base --paths fp32,bf16
"""

from __future__ import annotations

import argparse
import gc
import json
import warnings

import torch

import d4rt
from d4rt.device import fast_kinds, machine_name
from d4rt.io.video import as_video
from d4rt.model import D4RT, D4RTConfig
from d4rt.model.flops import flops_per_clip, flops_per_query
from d4rt.model.quantize import int8_available, quantize_int8
from d4rt.pipeline import precision as precisions
from d4rt.weights import EmbeddedModelWarning
from model import random_queries, timed

PATHS = ("fp32", "bf16", "int8", "int8-wo")
#: (frames, decoder queries) per preset: giant small enough for minutes on 2 cores
SIZES = {"embedded": (16, 4096), "base": (4, 2048), "giant": (2, 256)}


def path_model(model: D4RT, path: str) -> D4RT:
    """The model that runs ``path`` (an int8 copy for the int8 paths)."""
    if path == "int8":
        return quantize_int8(model, "dynamic")
    if path == "int8-wo":
        return quantize_int8(model, "weight_only")
    return model


def peak(path: str, n: int = 2048, seconds: float = 0.3) -> float:
    """FLOP/s of ``path``'s matmul: an n→n Linear on n rows run as the path runs its layers
    (fp32; bf16 autocast; quantized for int8). A bare bf16 ``a @ b`` is no reference on a CPU
    without bf16 hardware: it takes a slow generic kernel that autocast's linear avoids."""
    layer = path_model(torch.nn.Sequential(torch.nn.Linear(n, n)).eval(), path)
    x = torch.randn(n, n, generator=torch.Generator().manual_seed(0))
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=path == "bf16"):
        return 2 * n**3 / timed(lambda: layer(x), max(1, round(seconds / 0.05)))


def raw_errors(ref: dict, out: dict) -> dict:
    """Mean relative error of the raw decoder's P_z and |P| against fp32's."""
    p, r = out["points"].float(), ref["points"].float()
    z = ((p[..., 2] - r[..., 2]).abs() / r[..., 2].abs().clamp(min=1e-6)).mean()
    norm = ((p - r).norm(dim=-1) / r.norm(dim=-1).clamp(min=1e-6)).mean()
    return {"depth": float(z), "points": float(norm)}


def bench(name: str, model: D4RT, paths, frames: int, queries: int, repeats: int, video, rows: list) -> None:
    cfg = model.config
    frames = min(frames, cfg.max_frames)
    clip = torch.randint(0, 256, (frames, 256, 256, 3), generator=torch.Generator().manual_seed(1),
                         dtype=torch.uint8)
    warm_clip = clip[: cfg.tubelet[0]]
    q = random_queries(queries, frames)
    print(f"\n== {name}: encoder {model.num_parameters('encoder') / 1e6:.1f} M, decoder "
          f"{model.num_parameters('decoder') / 1e6:.1f} M params; {frames} frames of 256², {queries} queries",
          flush=True)
    reference = ref_raw = None
    for path in paths:
        m = path_model(model, path)
        autocast = path == "bf16"
        top = peak(path)
        enc_s = timed(lambda m=m, a=autocast: m.encode(clip, autocast=a), repeats,
                      lambda m=m, a=autocast: m.encode(warm_clip, autocast=a))
        enc_frac = flops_per_clip(cfg, frames) / enc_s / top
        scene = m.encode(clip, autocast=autocast)
        top = peak(path)
        dec_s = timed(lambda m=m, s=scene, a=autocast: m.decode(s, q, batch_size=queries, autocast=a), repeats,
                      lambda m=m, s=scene, a=autocast: m.decode(s, q[:64], autocast=a))
        dec_frac = flops_per_query(cfg, scene.F.shape[1]) * queries / dec_s / top
        raw = m.decode(scene, q, batch_size=queries, autocast=autocast, raw=True)
        ref_raw = raw if ref_raw is None else ref_raw
        err = raw_errors(ref_raw, raw)
        row = dict(preset=name, path=path, frames=frames, queries=queries, encoder_ms=enc_s * 1e3,
                   encoder_frac=enc_frac, decoder_qps=queries / dec_s, decoder_frac=dec_frac, peak=top, **{
                       f"raw_{k}": v for k, v in err.items()})
        if video is not None:  # the real depth and cameras of a short clip
            rec = d4rt.reconstruct(video, m, precision="bf16" if autocast else "fp32", resolution=(36, 64),
                                   outputs=("depth",), progress=False)
            reference = rec if reference is None else reference
            real = precisions.errors(reference, rec)
            row |= {"depth": real["depth"], "pose_deg": real["pose_deg"], "gate": precisions.within_bounds(real)}
        rows.append(row)
        real_text = (f"  depth {row['depth']:.3%} pose {row['pose_deg']:.3f}° gate {'pass' if row['gate'] else 'FAIL'}"
                     if "depth" in row else "")
        print(f"{path:8s} encoder {enc_s * 1e3:9.1f} ms ({enc_frac:4.0%})  decoder {queries / dec_s:8.0f} q/s "
              f"({dec_frac:4.0%} of {top / 1e9:5.0f} GFLOP/s)  raw err P_z {err['depth']:.2e} |P| {err['points']:.2e}"
              f"{real_text}", flush=True)
        del m, scene, raw
        gc.collect()


def efficiency(model: D4RT, path: str, batch: int, repeats: int) -> None:
    """The decoder's fraction of ``path``'s matmul peak at a large batch (16 frames)."""
    clip = torch.randint(0, 256, (16, 256, 256, 3), generator=torch.Generator().manual_seed(2), dtype=torch.uint8)
    m = path_model(model, path)
    autocast = path == "bf16"
    scene = m.encode(clip, autocast=autocast)
    q = random_queries(batch, 16)
    top = peak(path)
    sec = timed(lambda: m.decode(scene, q, batch_size=batch, autocast=autocast), repeats,
                lambda: m.decode(scene, q[:batch // 8], autocast=autocast))
    flops = flops_per_query(model.config, scene.F.shape[1]) * batch / sec
    after = peak(path)
    print(f"\nbase decoder, {path} (auto's pick here), 16 frames, {batch} queries: {batch / sec:,.0f} q/s = "
          f"{flops / 1e9:.0f} GFLOP/s = {flops / top:.0%} of the {path} matmul ({top / 1e9:.0f} GFLOP/s before, "
          f"{after / 1e9:.0f} after)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--presets", default="embedded,base,giant")
    p.add_argument("--paths", default=",".join(PATHS))
    p.add_argument("--video", default="/work/shared/data/videos/house.mp4", help="the embedded model's real clip")
    p.add_argument("--video-frames", type=int, default=8)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--efficiency-batch", type=int, default=8192, help="0: skip the base decoder efficiency run")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None, help="write the rows to this file")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")  # the embedded model's note, torchao's
    warnings.simplefilter("ignore", EmbeddedModelWarning)
    paths = [x for x in args.paths.split(",") if x.startswith("int8") is False or int8_available()]
    device = torch.device("cpu")
    auto = "bf16" if "bf16" in fast_kinds(device) else "fp32"
    print(f"{machine_name(device)}; {args.threads} threads; fast paths: {fast_kinds(device) or 'none'}"
          f" -> auto considers {['fp32', *fast_kinds(device)]}; paths measured: {paths}")
    rows: list[dict] = []
    for name in args.presets.split(","):
        if name == "embedded":
            model = d4rt.load_model(None, device="cpu")
            video = as_video(args.video, max_frames=args.video_frames)
        else:
            torch.manual_seed(0)
            model, video = D4RT(D4RTConfig.preset(name)).eval(), None
        frames, queries = SIZES.get(name, (4, 2048))
        bench(name, model, paths, frames, queries, args.repeats, video, rows)
        if name == "base" and args.efficiency_batch:
            efficiency(model, auto, args.efficiency_batch, max(args.repeats, 2))
        del model
        gc.collect()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
