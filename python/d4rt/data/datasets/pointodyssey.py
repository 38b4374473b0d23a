"""PointOdyssey (as downloaded: train/ val/ test/ folders of sequences), read with
`d4rt.data.readers.read_pointodyssey`:

    <root>/<split>/<sequence>/rgbs/rgb_00000.jpg
    <root>/<split>/<sequence>/depths/depth_00000.png   uint16, depth = value / 65535 * 1000 m
    <root>/<split>/<sequence>/anno.npz   trajs_2d (T,N,2) px, trajs_3d (T,N,3) world,
                                         visibs / valids (T,N), intrinsics (T,3,3),
                                         extrinsics (T,4,4) world -> camera

Clips carry tracks (world), depth, intrinsics and poses; characters and objects move, so
clips are not static.
"""

from __future__ import annotations

from pathlib import Path

from d4rt.data.clip import Clip
from d4rt.data.datasets.common import require, select_frames
from d4rt.data.readers import list_images, read_pointodyssey


def list_sequences(root: str | Path) -> list[str]:
    """'<split>/<sequence>' of every sequence folder with an anno.npz."""
    root = Path(root)
    return sorted(str(p.parent.relative_to(root)) for p in root.glob("*/*/anno.npz"))


def read(root: str | Path, sequence: str, start: int = 0, stop: int | None = None, stride: int = 1) -> Clip:
    """Frames start:stop:stride of '<split>/<sequence>'."""
    seq = Path(root) / sequence
    n = len(list_images(require(seq / "rgbs", "PointOdyssey rgbs/ folder")))
    frames = select_frames(n, start, stop, stride)
    clip = read_pointodyssey(seq, frames=frames)
    clip.name = f"{sequence.replace('/', '_')}_{start}"
    clip.meta.update(static=False, frames=frames)
    return clip
