"""``d4rt demo``: the main job on the embedded default model.

Reconstructs a clip of the synthetic TEST split (never seen in training), writes every
output and picture, and prints its accuracy against the exact ground truth next to fair
baselines (constant depth, static camera, COLMAP's focal prior, and the model's own tracks
held still).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from d4rt.data.synthetic import SyntheticConfig, generate, split_seeds
from d4rt.eval.runners import (
    BENCHMARKS,
    SYNTHETIC_TEST_CONFIG,
    evaluate_clip,
    static_baseline_reconstruction,
    static_tracks,
)
from d4rt.io.outputs import write_outputs
from d4rt.pipeline import reconstruct

#: (label, path into evaluate_clip's result, higher is better, the fair baseline it is
#: compared with: "trivial" = constant depth / static camera / COLMAP's focal prior,
#: "static tracks" = the model's own tracks held at their query-frame points)
ROWS = [
    ("depth AbsRel (scale&shift)", ("depth", "scale&shift", "abs_rel"), False, "trivial"),
    ("depth delta<1.25 (scale&shift)", ("depth", "scale&shift", "delta_1"), True, "trivial"),
    ("camera ATE (Sim(3)-aligned)", ("pose", "ate"), False, "trivial"),
    ("camera RPE rotation (deg)", ("pose", "rpe_rot_deg"), False, "trivial"),
    ("focal fx relative error", ("intrinsics", "fx_rel_error"), False, "trivial"),
    ("focal fy relative error", ("intrinsics", "fy_rel_error"), False, "trivial"),
    ("3D tracks APD (median scaling)", ("tracks", "median", "average_pts_within_thresh"), True,
     "static tracks"),
    ("world-frame tracks APD", ("world_tracks", "apd"), True, "static tracks"),
]


def _get(result: dict, path: tuple[str, ...]) -> float:
    section, *keys = path
    if section not in result:  # this clip lacks that ground truth
        return float("nan")
    value = result[section]
    for key in keys:
        value = value[key]  # a missing key is a bug: let it raise
    return float(value)


def run_demo(out: str | Path = "d4rt_demo", model=None, clip_index: int = 0, progress: bool = True) -> dict:
    """Run the demo; returns {label: {"d4rt": value, "baseline": value, ...}} (also saved as
    ``accuracy.json`` in ``out``). Baselines are fair: none starts from ground truth that
    the model does not get (the constant depth is scale-free after alignment)."""
    out = Path(out)
    clip = generate(SyntheticConfig(**SYNTHETIC_TEST_CONFIG), split_seeds("test")[clip_index])
    start = time.perf_counter()
    rec = reconstruct(clip.video, model, progress=progress)  # the default map grid
    seconds = time.perf_counter() - start
    tracks = rec.track(clip.track_queries)
    write_outputs(out, rec, clip.video, tracks)
    spec = BENCHMARKS["synthetic"]
    ours = evaluate_clip(clip, rec, spec)
    baselines = {"trivial": evaluate_clip(clip, static_baseline_reconstruction(clip), spec),
                 "static tracks": evaluate_clip(clip, static_tracks(rec), spec)}
    table = {label: {"d4rt": _get(ours, path), "baseline": _get(baselines[kind], path),
                     "baseline_kind": kind, "higher_is_better": hi}
             for label, path, hi, kind in ROWS}
    (out / "accuracy.json").write_text(json.dumps({"clip": clip.name, "seconds": seconds,
                                                   "metrics": table}, indent=2) + "\n")
    print(f"d4rt demo: {clip.name} ({clip.num_frames} frames, {clip.height}x{clip.width}), "
          f"reconstructed in {seconds:.1f} s; outputs in {out}/")
    print(f"{'metric':32s} {'d4rt':>9s} {'baseline':>9s}  baseline")
    for label, row in table.items():
        print(f"{label:32s} {row['d4rt']:9.4f} {row['baseline']:9.4f}  {row['baseline_kind']}")
    print("baselines: trivial = constant depth, static camera, focal 1.2*max(W,H); "
          "static tracks = the model's own tracks held at their query-frame points")
    return table
