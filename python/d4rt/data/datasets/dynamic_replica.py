"""Dynamic Replica (facebookresearch/dynamic_stereo), as downloaded, read with
`d4rt.data.readers.dynamic_replica_clip`:

    <root>/<split>/frame_annotations_<split>.jgz   gzipped JSON list of frame entries
        (sequence_name, frame_number, camera_name 'left'/'right', image.path, depth.path,
        depth.scale_adjustment, viewpoint (PyTorch3D), trajectories.path), paths relative
        to <root>/<split>
    <root>/<split>/<sequence>/images/..., depths/*.geometric.png (16-bit png holding float16
        bits), trajectories/*.pth (traj_2d, traj_3d_world, verts_inds_vis)

Verified against facebookresearch/dynamic_stereo datasets/dynamic_stereo_datasets.py
(annotation file at <root>/<split>/, paths joined to <root>/<split>, depth read as uint16
reinterpreted as float16) and its notebooks/Dynamic_Replica_demo.ipynb (the annotation
dataclass: camera_name, trajectories). One sequence per camera; the animated characters
move, so clips are not static. An entry set with neither depth nor trajectories is an error.
"""

from __future__ import annotations

from pathlib import Path

from d4rt.data.clip import Clip
from d4rt.data.datasets.common import select_frames
from d4rt.data.readers import dynamic_replica_clip, dynamic_replica_frames, list_dynamic_replica

CAMERAS = ("left", "right")


def list_sequences(root: str | Path) -> list[str]:
    """'<split>/<sequence>/<camera>' of every split with a frame_annotations_<split>.jgz."""
    root = Path(root)
    splits = sorted(p.parent.name for p in root.glob("*/frame_annotations_*.jgz")
                    if p.name == f"frame_annotations_{p.parent.name}.jgz")
    return [f"{split}/{seq}/{cam}" for split in splits for seq in list_dynamic_replica(root, split)
            for cam in CAMERAS]


def read(root: str | Path, sequence: str, start: int = 0, stop: int | None = None, stride: int = 1) -> Clip:
    """Frames start:stop:stride (frame_number order) of '<split>/<sequence>/<camera>'."""
    parts = sequence.split("/")
    if len(parts) != 3 or parts[2] not in CAMERAS:
        raise ValueError(f"Dynamic Replica sequence must be '<split>/<sequence>/<left|right>', got {sequence!r}")
    split, name, camera = parts
    entries = dynamic_replica_frames(root, name, split, camera)
    frames = select_frames(len(entries), start, stop, stride)
    clip = dynamic_replica_clip(root, split, [entries[i] for i in frames], name, camera)
    if clip.depth is None and clip.tracks_3d is None:
        raise ValueError(f"Dynamic Replica {sequence!r}: the selected frames have neither depth.path "
                         "nor trajectories.path in every annotation entry")
    clip.name = f"{sequence.replace('/', '_')}_{start}"
    clip.meta.update(static=False, frames=[entries[i]["frame_number"] for i in frames])
    return clip
