"""Readers of the paper's training datasets in their official on-disk layouts (docs/data.md).

Each module has ``list_sequences(root)`` and ``read(root, sequence, start=0, stop=None,
stride=1)`` returning a `Clip` (OpenCV axes, world_to_cam, metres, invalid depth = 0;
``meta["static"]`` says whether the scene may be queried at any t_tgt). Only the selected
frames are read.
"""

from __future__ import annotations

from types import ModuleType

from d4rt.data.datasets import blendedmvs, co3d, mvs_synth, scannet, scannetpp, tartanair, vkitti2

DATASETS: dict[str, ModuleType] = {
    "blendedmvs": blendedmvs,
    "co3d": co3d,
    "mvs_synth": mvs_synth,
    "scannet": scannet,
    "scannetpp": scannetpp,
    "tartanair": tartanair,
    "vkitti2": vkitti2,
}


def dataset(name: str) -> ModuleType:
    """The reader module of ``name`` (a ValueError listing the known names otherwise)."""
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; known: {sorted(DATASETS)}")
    return DATASETS[name]
