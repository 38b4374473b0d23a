"""The paper's tables from benchmark runs (`paper_tables`, `tables_markdown`): one row for
the evaluated method beside the reference's D4RT row (:data:`PAPER_ROW`) and the best
reference value of each column (:data:`BEST`, with the rows holding it), and the
differences. The reference is by default :data:`PAPER_REFERENCE`, every row the paper
prints, or a ``--reference`` file.

Values are in the units the tables print: AJ / APD / OA / AUC ×100, depth AbsRel as a
fraction, ATE / RPE-T / L1 in the ground truth's units, RPE-R in degrees. A reference file::

    {"tables": {"video_depth": {"D4RT (paper)": {"source": "arXiv 2512.08924, Table 5",
                                                 "values": {"sintel/abs_rel_s": 0.0}}}},
     "ablations": {"backbone_size": {"ViT-B": {"source": "...", "values": {"sintel/ate": 0.0}}}}}

maps a table id (:data:`TABLES`) to rows, each with its ``source`` and ``values`` by column id
(``<benchmark>/<metric>``, listed in docs/eval.md and by :func:`column_ids`); the optional
``"ablations"`` maps an ablation id (:data:`ABLATIONS`, tables the suite does not produce) to
rows of the same form, a row printed as a difference from another naming it in
``"difference_from"``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from d4rt.eval.tables import describe_maps

PAPER_REFERENCE = Path(__file__).with_name("paper_reference.json")
"""Every row the paper prints in the tables the suite produces and in its ablations, with the
table each comes from, in the schema of :func:`read_reference` (checked against the paper's
LaTeX by tests/eval/test_paper_reference.py)."""
PAPER_ROW = "D4RT (paper)"
"""The reference row shown beside the method's: the paper's own D4RT numbers."""
BEST = "best baseline"
"""The row of each column's best reference value over the rows other than :data:`PAPER_ROW`
(with the shipped reference: the best method the paper compares D4RT with, per column)."""
HELD_BY = "best held by"
"""The line of ``paper_tables.md`` under :data:`BEST` naming the rows holding each value."""

TAPVID3D_SOURCES = (("drivetrack", "DriveTrack"), ("adt", "ADT"), ("pstudio", "PStudio"))
KITTI_ODOMETRY_SEQUENCES = tuple(f"{i:02d}" for i in range(11))


@dataclass(frozen=True)
class Column:
    """One cell of the method's row: ``path`` into ``{"summary": ..., "sequences": {name:
    scores}}`` of run ``benchmark``, ×100 when ``percent``."""

    id: str
    label: str
    benchmark: str
    path: tuple[str, ...]
    percent: bool = False
    digits: int | None = None  # decimals printed (None: 1 for percentages, else 3)
    paper: bool = True  # False: d4rt's own column, the paper prints no such number

    @property
    def decimals(self) -> int:
        return self.digits if self.digits is not None else 1 if self.percent else 3

    @property
    def higher_is_better(self) -> bool:
        """The direction the label's arrow gives (↑ higher, ↓ lower is better)."""
        return "↑" in self.label


@dataclass(frozen=True)
class Table:
    id: str
    title: str
    columns: tuple[Column, ...]


def _tracking(benchmark: str) -> tuple[Column, ...]:
    metrics = (("aj", "AJ↑", "average_jaccard"), ("apd", "APD₃D↑", "average_pts_within_thresh"),
               ("oa", "OA↑", "occlusion_accuracy"))
    parts = [(key, name, ("per_source", key)) for key, name in TAPVID3D_SOURCES] + [("average", "Avg", ("overall",))]
    return tuple(Column(f"{key}/{m}", f"{name} {label}", benchmark,
                        ("summary", "tracks", "median", *where, field), True, paper=key != "average")
                 for key, name, where in parts for m, label, field in metrics)


def _world_tracking(benchmark: str) -> tuple[Column, ...]:
    return tuple(Column(f"{key}/{m}", f"{name} {label}", benchmark,
                        ("summary", "world_tracks", "per_source", key, m), pct)
                 for key, name in TAPVID3D_SOURCES[:2]
                 for m, label, pct in (("apd", "APD₃D↑", True), ("l1", "L1↓", False)))


def _per_benchmark(benchmarks, metrics) -> tuple[Column, ...]:
    """Columns ``<key>/<metric>`` of each (key, name, benchmark) row of ``benchmarks``."""
    return tuple(Column(f"{key}/{m}", f"{name} {label}", b, ("summary", *path), pct)
                 for key, name, b in benchmarks for m, label, path, pct in metrics)


DEPTH_BENCHMARKS = (("sintel", "Sintel", "sintel"), ("scannet", "ScanNet", "scannet"),
                    ("kitti_depth", "KITTI", "kitti_depth"), ("bonn", "Bonn", "bonn"))
POINTCLOUD_BENCHMARKS = (("sintel", "Sintel", "sintel"), ("scannet", "ScanNet", "scannet"))
POSE_BENCHMARKS = (("sintel", "Sintel", "sintel_pose"), ("scannet", "ScanNet", "scannet"))
"""(column key, label, benchmark) of each table's datasets: Sintel's pose is the 14-sequence
``sintel_pose``, its depth and point clouds every sequence (``sintel``)."""
DECODING_LABELS = (("no_patch", "①", "no patch, encoder grid"),
                   ("input_default", "②", "input patch, encoder grid"),
                   ("input_original", "③", "input patch, original grid"),
                   ("original_original", "④", "original patch, original grid"))
"""The high-resolution ablation's configurations (``d4rt.eval.benchmarks.DECODING_CONFIGS``)
with the paper's numbers."""

TABLES: tuple[Table, ...] = (
    Table("tracking_camera", "3D tracking, camera frame (TAPVid-3D, median scaling)", _tracking("tapvid3d")),
    Table("tracking_camera_gt_intrinsics", "3D tracking, camera frame, with GT intrinsics (TAPVid-3D, median scaling)",
          _tracking("tapvid3d_gt_intrinsics")),
    Table("tracking_world", "3D tracking, world frame (TAPVid-3D, St4RTrack protocol, per-trajectory scale)",
          _world_tracking("tapvid3d")),
    Table("tracking_world_gt_intrinsics", "3D tracking, world frame, with GT intrinsics (TAPVid-3D, St4RTrack "
          "protocol, per-trajectory scale)", _world_tracking("tapvid3d_gt_intrinsics")),
    Table("video_depth", "Video depth, AbsRel (S: scale, SS: scale & shift)", _per_benchmark(
        DEPTH_BENCHMARKS, (("abs_rel_s", "AbsRel↓ (S)", ("depth", "scale", "abs_rel"), False),
                           ("abs_rel_ss", "AbsRel↓ (SS)", ("depth", "scale&shift", "abs_rel"), False)))),
    Table("pointcloud", "Point cloud L1", _per_benchmark(
        POINTCLOUD_BENCHMARKS, (("l1", "L1↓", ("pointcloud", "l1"), False),))),
    Table("camera_pose", "Camera pose (ATE / RPE after Sim(3) alignment; RealEstate10K pose AUC@30, VGGT protocol)",
          _per_benchmark(POSE_BENCHMARKS, (("ate", "ATE↓", ("pose", "ate"), False),
                                           ("rpe_trans", "RPE-T↓", ("pose", "rpe_trans"), False),
                                           ("rpe_rot", "RPE-R↓ (°)", ("pose", "rpe_rot_deg"), False)))
          + (Column("realestate10k/auc_30", "RE10K AUC@30↑", "realestate10k", ("summary", "pose", "auc_30"), True),)),
    Table("high_resolution", "High-resolution decoding (Sintel; paper appendix C): AbsRel and PDBE ε_acc (px) "
          "under S / SS alignment, encoder-grid depth upsampled to the ground truth; "
          + "; ".join(f"{number} {what}" for _, number, what in DECODING_LABELS),
          tuple(Column(f"{key}/{m}{suffix}", f"{number} {label} ({tag})", f"highres_{key}", ("summary", *path))
                for key, number, _ in DECODING_LABELS
                for suffix, tag, alignment in (("_s", "S", "scale"), ("_ss", "SS", "scale&shift"))
                for m, label, path in (("abs_rel", "AbsRel↓", ("depth", alignment, "abs_rel")),
                                       ("pdbe_acc", "PDBE↓", ("depth_boundaries", alignment, "pdbe_acc"))))),
    Table("long_video", "Long video: KITTI odometry ATE (chunked, no loop closure, Sim(3) alignment)",
          tuple(Column(f"{s}/ate", f"{s} ATE↓", "kitti_odometry", ("sequences", s, "pose", "ate"), paper=False)
                for s in KITTI_ODOMETRY_SEQUENCES)
          + (Column("mean/ate", "mean ATE↓", "kitti_odometry", ("summary", "pose", "ate"), paper=False),
             Column("00_1000/ate", "00, first 1000 frames ATE↓", "kitti_odometry_00_1000",
                    ("summary", "pose", "ate")))),
    Table("throughput", "Throughput (protocol of the paper's Table 3, arXiv v2, this device)",
          tuple(Column(f"tracks_{t}fps", f"tracks @ {t} FPS↑", "throughput", ("summary", "tracks", t), digits=0)
                for t in ("60", "24", "10", "1"))
          + (Column("pose_fps", "pose FPS↑", "throughput", ("summary", "pose_fps"), digits=1),)),
)
"""The paper's tables, in its order; each column names the benchmark it comes from."""


SINTEL_ABLATION_COLUMNS = ("sintel/abs_rel_s", "sintel/abs_rel_ss", "sintel/ate", "sintel/rpe_trans", "sintel/rpe_rot")
ABLATIONS: dict[str, tuple[str, ...]] = {
    "local_patch": SINTEL_ABLATION_COLUMNS,  # Table 7
    "auxiliary_losses": SINTEL_ABLATION_COLUMNS,  # Table 8
    "backbone_size": SINTEL_ABLATION_COLUMNS,  # Table 9
    "initialization": SINTEL_ABLATION_COLUMNS,  # Table 11
    "patch_size": ("sintel/depth_mean", "sintel/pose_mean"),  # Figure 10: mean of AbsRel S, SS; of ATE, RPE-T, RPE-R
}
"""The paper's ablations (on Sintel; other trained models, so the suite does not produce them)
by id, with the column ids a reference file's ``"ablations"`` may name (those of
:data:`TABLES` where the metric is the same)."""


def column_ids() -> dict[str, list[str]]:
    """Column ids by table id (what a reference file may name)."""
    return {t.id: [c.id for c in t.columns] for t in TABLES}


DELTA = "Δ "
"""How a difference row's name starts ("Δ <method> − <row>"); no other row's may."""


def _finite(value: Any) -> bool:
    """Whether ``value`` is a JSON number (not a bool) that is a finite float."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond the float range
        return False


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"


def _check_rows(where: str, table: str, rows: Any, known: Sequence[str], differences: bool) -> None:
    """A ValueError naming ``where`` and the entry unless ``rows`` is {row: {"source": str,
    "values": {column of ``known``: finite number}}}, with ``"difference_from": <another row>``
    where ``differences``."""
    keys = {"source", "values", *(("difference_from",) if differences else ())}
    row_schema = '{"source": str, "values": {column: number}' + (', "difference_from"?: row}' if differences else "}")
    if not isinstance(rows, dict):
        raise ValueError(f"{where}: {table} must be {{row name: {row_schema}}}, got {_shown(rows)}")
    for row, entry in rows.items():
        if row.startswith(DELTA):
            raise ValueError(f"{where}: {table}/{row}: a row name may not start with {DELTA!r} "
                             "(the mark of the difference rows)")
        if row in (BEST, HELD_BY):
            raise ValueError(f"{where}: {table}/{row}: {row!r} is the name of the tables' best-value row")
        if not (isinstance(entry, dict) and isinstance(entry.get("source"), str)
                and isinstance(entry.get("values"), dict)) or set(entry) - keys:
            raise ValueError(f"{where}: {table}/{row} must be {row_schema}")
        base = entry.get("difference_from")
        if "difference_from" in entry and not (isinstance(base, str) and base != row
                                               and isinstance(rows.get(base), dict)
                                               and "difference_from" not in rows[base]):
            raise ValueError(f"{where}: {table}/{row}: difference_from must name another row of {table} "
                             f"that is no difference itself, got {_shown(base)}")
        for column, value in entry["values"].items():
            if column not in known:
                raise ValueError(f"{where}: {table}/{row}: unknown column {column!r}; known: {list(known)}")
            if not _finite(value):
                raise ValueError(f"{where}: {table}/{row}/{column} must be a finite number, got {_shown(value)}")


def read_reference(path: str | Path, section: str = "tables") -> dict[str, dict[str, dict[str, Any]]]:
    """A reference-rows file, checked whole, and its ``section``: ``"tables"``, table →
    row → {"source": str, "values": {column: finite number}}, or ``"ablations"`` (the same by
    ablation id, {} when absent); a ValueError naming the file and the bad entry otherwise."""
    if section not in ("tables", "ablations"):
        raise ValueError(f"section must be 'tables' or 'ablations', got {section!r}")
    where = f"reference {str(path)!r}"
    try:
        data = json.loads(Path(path).read_text())
    except ValueError as exc:  # not UTF-8, not JSON, or an integer too long to read
        raise ValueError(f"{where}: not a JSON file ({exc})") from None
    if not (isinstance(data, dict) and isinstance(data.get("tables"), dict)
            and isinstance(data.get("ablations", {}), dict) and set(data) <= {"tables", "ablations"}):
        raise ValueError(f"{where}: expected {{\"tables\": {{table id: {{row: ...}}}}}} and optionally "
                         "\"ablations\" of the same form")
    for name, known, differences in (("tables", column_ids(), False), ("ablations", ABLATIONS, True)):
        for table, rows in data.get(name, {}).items():
            if table not in known:
                raise ValueError(f"{where}: unknown {name[:-1]} {table!r}; known: {sorted(known)}")
            _check_rows(where, table, rows, known[table], differences)
    return data.get(section, {})


def check_row_names(method: str, reference: Mapping[str, Mapping[str, Any]] | None) -> None:
    """A ValueError when the method's row name ``method`` is a reference row's, or starts
    like a difference row's: one row would silently replace the other."""
    if method.startswith(DELTA):
        raise ValueError(f"method name {method!r} may not start with {DELTA!r} (the mark of the difference rows); "
                         "pass another --method")
    if method in (BEST, HELD_BY):
        raise ValueError(f"method name {method!r} is the name of the tables' best-value row; pass another --method")
    for table, rows in (reference or {}).items():
        if method in rows:
            raise ValueError(f"method name {method!r} is also a reference row ({table}/{method}): "
                             "pass another --method, or rename the row in the reference file")


def _lookup(view: Mapping[str, Any], path: Sequence[str]):
    for key in path:
        if not isinstance(view, Mapping) or key not in view:
            return None
        view = view[key]
    return None if view is None or (isinstance(view, float) and math.isnan(view)) else float(view)


def best_values(table: Table, rows: Mapping[str, Mapping[str, float | None]]) -> dict[str, tuple[float, list[str]]]:
    """Each column's best value over ``rows`` (row → column → value | None): the highest
    where higher is better, else the lowest, with the rows holding it (ties: all, in row
    order); columns no row has a value for are left out."""
    best = {}
    for c in table.columns:
        given = {row: v[c.id] for row, v in rows.items() if v.get(c.id) is not None}
        if given:
            value = (max if c.higher_is_better else min)(given.values())
            best[c.id] = (value, [row for row, v in given.items() if v == value])
    return best


def paper_tables(runs: Mapping[str, Mapping[str, Any]], method: str,
                 reference: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None) -> dict[str, Any]:
    """Every table of :data:`TABLES` from ``runs`` (benchmark → :meth:`BenchmarkRun.to_dict`):
    ``{table id: {"title", "columns": [{id, label, benchmark, percent, decimals, paper,
    higher_is_better}], "rows": {row: {column: value | None}}, "best_held_by": {column:
    [reference rows]}, "sources": {reference row: source}, "missing_benchmarks": [...],
    "data_notes": {benchmark: [how its data differs from the protocol's]}, "maps": {benchmark:
    how its maps were decoded (a summary's ``maps``)}}}``. The rows: the
    method's, the reference's :data:`PAPER_ROW` (when it has one), :data:`BEST` (each
    column's best over the reference rows but :data:`PAPER_ROW`, :func:`best_values`; when
    there are such rows), each
    of those two followed by "Δ <method> − <row>" (None where either side is absent)."""
    check_row_names(method, reference)
    views = {b: {"summary": r["summary"], "sequences": {s["name"]: s for s in r.get("per_sequence", [])}}
             for b, r in runs.items()}
    out = {}
    for table in TABLES:
        own = {c.id: None if c.benchmark not in views else _lookup(views[c.benchmark], c.path) for c in table.columns}
        own = {k: (100 * v if v is not None and c.percent else v) for c, (k, v) in zip(table.columns, own.items())}
        entries = (reference or {}).get(table.id, {})
        given = {name: {c.id: entry["values"].get(c.id) for c in table.columns} for name, entry in entries.items()}
        baselines = {name: row for name, row in given.items() if name != PAPER_ROW}
        best = best_values(table, baselines)
        shown = {PAPER_ROW: given[PAPER_ROW]} if PAPER_ROW in given else {}
        if baselines:
            shown[BEST] = {c.id: best[c.id][0] if c.id in best else None for c in table.columns}
        rows = {method: own}
        for name, ref in shown.items():
            rows[name] = ref
            rows[f"{DELTA}{method} − {name}"] = {k: None if own[k] is None or ref[k] is None else own[k] - ref[k]
                                           for k in own}
        out[table.id] = {
            "title": table.title, "rows": rows,
            "best_held_by": {column: holders for column, (_, holders) in best.items()},
            "sources": {name: entry["source"] for name, entry in entries.items()},
            "columns": [{"id": c.id, "label": c.label, "benchmark": c.benchmark, "percent": c.percent,
                         "decimals": c.decimals, "paper": c.paper, "higher_is_better": c.higher_is_better}
                        for c in table.columns],
            "missing_benchmarks": sorted({c.benchmark for c in table.columns} - set(views)),
            "data_notes": {b: views[b]["summary"]["data_notes"]
                           for b in sorted({c.benchmark for c in table.columns} & set(views))
                           if views[b]["summary"].get("data_notes")},
            "maps": {b: views[b]["summary"]["maps"] for b in sorted({c.benchmark for c in table.columns} & set(views))
                     if views[b]["summary"].get("maps")},
        }
    return out


def _cell(value, row: str, method: str, digits: int) -> str:
    """A printed value: signed in a difference row; "n/a" where the method has none, "—"
    where a reference row has none."""
    if value is None:
        return "n/a" if row == method else "—"
    return f"{value:+.{digits}f}" if row.startswith(DELTA) else f"{value:.{digits}f}"


OWN = "‡"
"""The mark of d4rt's own columns (:attr:`Column.paper` False) in ``paper_tables.md``."""


def tables_markdown(tables: Mapping[str, Any], method: str) -> str:
    """``paper_tables.md``: each table with the method's row, the reference's D4RT row, the
    best baseline value of each column and the rows holding it, and the differences; notes
    say where each reference row comes from, which benchmarks were absent and how the
    method's maps were decoded (dense or adaptive: ``d4rt eval --map-sampling``)."""
    parts = [f"# Paper tables: {method}\n",
             "n/a: not measured in this run (its benchmark's data was absent, or the metric is undefined); "
             "—: the reference row has no value there (rows: `--reference`, see docs/eval.md). "
             f"{BEST}: the best value in that column of the reference rows other than {PAPER_ROW} (↑ the "
             "highest, ↓ the lowest; by default every method the paper compares D4RT with), the rows holding "
             "it on the line below. "
             f"{OWN}: d4rt's own column, the paper prints no such number (the TAPVid-3D average over its "
             "sources; KITTI odometry per sequence and their mean). AJ / APD / OA / AUC ×100.\n"]
    for table in tables.values():
        columns = table["columns"]
        header = ["Method", *[c["label"] + ("" if c["paper"] else f" {OWN}") for c in columns]]
        lines = [f"## {table['title']}\n", "| " + " | ".join(header) + " |",
                 "|" + "|".join(["---"] * len(header)) + "|"]
        differs = table.get("data_notes", {})  # its cells are marked, never set beside the paper's as equal
        for row, values in table["rows"].items():
            cells = [_cell(values[c["id"]], row, method, c["decimals"])
                     + ("†" if row == method and c["benchmark"] in differs and values[c["id"]] is not None else "")
                     for c in columns]
            lines.append("| " + " | ".join([row, *cells]) + " |")
            if row == BEST:
                held = table["best_held_by"]
                lines.append("| " + " | ".join([HELD_BY, *[", ".join(held.get(c["id"], ["—"])) for c in columns]])
                             + " |")
        by_source: dict[str, list[str]] = {}
        for row, source in table["sources"].items():
            by_source.setdefault(source, []).append(row)
        notes = [f"{', '.join(rows)}: {source}" for source, rows in by_source.items()] or ["no reference rows given"]
        if differs:
            notes.append("† computed on other data than the paper's: "
                         + "; ".join(f"{b}: {', '.join(n)}" for b, n in differs.items()))
        if table["missing_benchmarks"]:
            notes.append("not run (see below): " + ", ".join(table["missing_benchmarks"]))
        if table.get("maps"):
            notes.append("maps " + "; ".join(f"{b}: {describe_maps(m)}" for b, m in table["maps"].items()))
        parts.append("\n".join(lines) + "\n\n" + "; ".join(notes) + "\n")
    return "\n".join(parts)
