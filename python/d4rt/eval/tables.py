"""Markdown tables laid out like the paper's Tables 4–6 (arXiv v2), and strict JSON.

* Camera-coordinate 3D tracking (TAPVid-3D): one row per method, AJ / APD_3D / OA per
  source then their average, one table per scaling mode; ×100.
* World-coordinate 3D tracking (St4RTrack protocol): APD_3D (×100) and EPE per source.
* Video depth, camera pose and point clouds: AbsRel and δ<1.25 under S and SS alignment,
  ATE, RPE-trans, RPE-rot (°), AUC@30 (VGGT protocol), point-cloud L1; δ and AUC ×100.
* Depth boundaries: PDBE ε_acc (px) under S and SS alignment.
* Intrinsics: median relative fx and fy errors (×100) and the fx/fy ratio.

A table is omitted when the run has none of its metrics. "—" marks a missing value. A line
under the tables says how each method's maps were decoded (:func:`maps_line`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from d4rt.atomic import atomic_path

SOURCE_NAMES = {"adt": "ADT", "drivetrack": "DriveTrack", "pstudio": "PStudio"}


def _fmt(value, percent: bool = False, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    return f"{100 * value:.1f}" if percent else f"{value:.{digits}f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _per_source_table(parts, columns) -> str:
    """parts: [(method, {"per_source": ..., "overall": ...})]; columns: [(key, label, pct)]."""
    sources = sorted({s for _, t in parts for s in t["per_source"]})
    header = ["Method"]
    for s in [*sources, "average"]:
        name = SOURCE_NAMES.get(s, s.capitalize())
        header += [f"{name} {label}" for _, label, _ in columns]
    rows = []
    for method, t in parts:
        row = [method]
        for block in [t["per_source"].get(s, {}) for s in sources] + [t["overall"]]:
            row += [_fmt(block.get(key), percent=pct) for key, _, pct in columns]
        rows.append(row)
    return _table(header, rows)


def tracking_table(runs: Sequence[Mapping[str, Any]], scaling: str) -> str | None:
    """The paper's camera-frame tracking layout (arXiv v2 Table 4) for one scaling mode;
    ``runs`` are :meth:`BenchmarkRun.to_dict` dicts."""
    parts = [(r["method"], r["summary"].get("tracks", {}).get(scaling)) for r in runs]
    parts = [(m, t) for m, t in parts if t]
    if not parts:
        return None
    columns = [("average_jaccard", "AJ↑", True), ("average_pts_within_thresh", "APD₃D↑", True),
               ("occlusion_accuracy", "OA↑", True)]
    return (f"**Camera-coordinate 3D tracking (TAPVid-3D protocol, scaling = {scaling})**\n\n"
            + _per_source_table(parts, columns))


def world_tracking_table(runs: Sequence[Mapping[str, Any]]) -> str | None:
    """World-coordinate 3D tracking (St4RTrack protocol), APD and EPE per source."""
    parts = [(r["method"], r["summary"].get("world_tracks")) for r in runs]
    parts = [(m, t) for m, t in parts if t]
    if not parts:
        return None
    columns = [("apd", "APD₃D↑", True), ("epe", "EPE↓", False)]
    return ("**World-coordinate 3D tracking (St4RTrack protocol, per-trajectory scale)**\n\n"
            + _per_source_table(parts, columns))


def depth_pose_table(runs: Sequence[Mapping[str, Any]]) -> str | None:
    """Video depth (S and SS), camera pose and point clouds (the paper's Tables 5 and 6, arXiv v2)."""
    runs = [r for r in runs if any(k in r["summary"] for k in ("depth", "pose", "pointcloud"))]
    if not runs:
        return None
    header = ["Method", "AbsRel↓ (S)", "δ<1.25↑ (S)", "AbsRel↓ (SS)", "δ<1.25↑ (SS)",
              "ATE↓", "RPE-T↓", "RPE-R↓ (°)", "AUC@30↑ (VGGT)", "Points L1↓"]
    rows = []
    for r in runs:
        d, p = r["summary"].get("depth", {}), r["summary"].get("pose", {})
        pc = r["summary"].get("pointcloud", {})
        s, ss = d.get("scale", {}), d.get("scale&shift", {})
        rows.append([r["method"], _fmt(s.get("abs_rel")), _fmt(s.get("delta_1"), True),
                     _fmt(ss.get("abs_rel")), _fmt(ss.get("delta_1"), True),
                     _fmt(p.get("ate")), _fmt(p.get("rpe_trans")), _fmt(p.get("rpe_rot_deg")),
                     _fmt(p.get("auc_30"), True), _fmt(pc.get("l1"))])
    return "**Video depth, camera pose and point clouds**\n\n" + _table(header, rows)


def boundary_table(runs: Sequence[Mapping[str, Any]]) -> str | None:
    """Depth boundaries: PDBE ε_acc (px) of the aligned depth, S and SS, and the frames scored."""
    runs = [r for r in runs if r["summary"].get("depth_boundaries")]
    if not runs:
        return None
    header = ["Method", "PDBE↓ (S)", "PDBE↓ (SS)", "frames"]
    rows = [[r["method"], _fmt(b.get("scale", {}).get("pdbe_acc")), _fmt(b.get("scale&shift", {}).get("pdbe_acc")),
             str(next(iter(b.values()))["frames"])]  # one count: the gt's frames with an edge
            for r in runs for b in [r["summary"]["depth_boundaries"]]]
    return "**Depth boundaries (PDBE ε_acc, px)**\n\n" + _table(header, rows)


def intrinsics_table(runs: Sequence[Mapping[str, Any]]) -> str | None:
    """Focal accuracy: median relative fx / fy error (×100) and the fx/fy ratio."""
    runs = [r for r in runs if "intrinsics" in r["summary"]]
    if not runs:
        return None
    header = ["Method", "fx rel. error↓ (%)", "fy rel. error↓ (%)", "fx/fy", "fx/fy (gt)"]
    rows = [[r["method"], _fmt(k.get("fx_rel_error"), True), _fmt(k.get("fy_rel_error"), True),
             _fmt(k.get("fx_fy_ratio")), _fmt(k.get("fx_fy_ratio_gt"))]
            for r in runs for k in [r["summary"]["intrinsics"]]]
    return "**Intrinsics (median over frames of |f − f*| / f*)**\n\n" + _table(header, rows)


def markdown_report(runs: Sequence[Mapping[str, Any]]) -> str:
    """All tables that the runs have numbers for, in paper order, for one benchmark."""
    if not runs:
        raise ValueError("runs must not be empty")
    bench = runs[0]["benchmark"]
    n = runs[0]["summary"].get("num_sequences", 0)
    scalings: list[str] = []
    for r in runs:
        for s in r["summary"].get("tracks", {}):
            if s not in scalings:
                scalings.append(s)
    tables = [tracking_table(runs, s) for s in scalings]
    tables += [world_tracking_table(runs), depth_pose_table(runs), boundary_table(runs), intrinsics_table(runs)]
    tables += [maps_line(r) for r in runs] + [data_section(r) for r in runs]
    body = "\n\n".join(t for t in tables if t)
    skipped = len(runs[0]["summary"].get("skipped", ()))
    return f"## Benchmark `{bench}` ({n} sequences{f' scored, {skipped} skipped' if skipped else ''})\n\n{body}\n"


def describe_maps(maps: Mapping[str, Any]) -> str:
    """A summary's ``maps`` in words: "adaptive, tolerance 0.002, 1,234,567 queries"."""
    tolerance = f", tolerance {maps['tolerance']:g}" if "tolerance" in maps else ""
    return f"{maps['sampling']}{tolerance}, {maps['queries']:,} queries"


def maps_line(run: Mapping[str, Any]) -> str | None:
    """"<method>: maps dense, 5,603,328 queries" from ``summary["maps"]``; None for a run whose
    answers were not decoded (a ground-truth stand-in) or that decoded no map."""
    maps = run["summary"].get("maps")
    return f"{run['method']}: maps {describe_maps(maps)}" if maps else None


def data_section(run: Mapping[str, Any]) -> str | None:
    """How a run's data differs from its protocol's (``summary["data_notes"]``) and the
    sequences it skipped with the reason (``summary["skipped"]``); None when neither."""
    summary = run["summary"]
    notes = [f"- {note}" for note in summary.get("data_notes", ())]
    notes += [f"- skipped `{s['sequence']}`: {s['reason']}" for s in summary.get("skipped", ())]
    return f"**{run['method']}: other data than the protocol's**\n\n" + "\n".join(notes) if notes else None


def _strict(x):
    """NaN/inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(x, Mapping):
        return {str(k): _strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_strict(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, str):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(data: Any, path: str | Path) -> Path:
    """``data`` as strict JSON (NaN as null) at ``path``, published atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_strict(data), indent=2, allow_nan=False))
    return Path(path)


def write_text(text: str, path: str | Path) -> Path:
    """``text`` at ``path``, published atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_results(run: Mapping[str, Any], out_dir: str | Path, markdown: str | None = None) -> tuple[Path, Path]:
    """Write ``<benchmark>.json`` (summary + per-sequence results, NaN as null) and
    ``<benchmark>.md`` (``markdown``, by default the tables of :func:`markdown_report`) into
    ``out_dir``, each atomically; returns both paths."""
    out = Path(out_dir)
    json_path = write_json(run, out / f"{run['benchmark']}.json")
    md_path = write_text(markdown_report([run]) if markdown is None else markdown, out / f"{run['benchmark']}.md")
    return json_path, md_path
