"""Optional dependencies, installed by the package's extras (``pip install "d4rt-recon[NAME]"``).

`require` imports one of them where a feature needs it, or raises `MissingExtra`, a one-line
ImportError naming the extra that installs it (the CLI prints it as ``d4rt: error: ...``).
"""

from __future__ import annotations

import importlib
from types import ModuleType

# The PyPI distribution: "d4rt" on PyPI is another project (lucidrains' d4rt), so this one is
# published as d4rt-recon; its import package and command are still ``d4rt``.
DISTRIBUTION = "d4rt-recon"

# extra -> what it installs (pyproject.toml [project.optional-dependencies]; README "Extras")
EXTRAS: dict[str, str] = {
    "viewer": "rerun-sdk: the 3D viewer (d4rt view)",
    "hub": "huggingface_hub + pyyaml: models by name or Hub repo id (d4rt weights, --model NAME)",
    "opend4rt": "pyyaml: OpenD4RT checkpoints with their model.yaml",
    "data": "OpenEXR + pyarrow: training-set readers for MVS-Synth (.exr depth) and Waymo Open (parquet)",
    "bench": "scipy: the reference solver of benchmarks/distortion.py",
    "gsplat": "pycolmap: the gsplat export of a fitted lens (COLMAP's undistortion to PINHOLE frames)",
    "int8": "torchao: int8 precision (precision='int8'; 'auto' considers it on CPUs with VNNI or AMX)",
}


class MissingExtra(ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


def install_hint(extra: str) -> str:
    """'pip install "d4rt-recon[<extra>]"' for a known extra."""
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; known: {sorted(EXTRAS)}")
    return f'pip install "{DISTRIBUTION}[{extra}]"'


def require(module: str, extra: str, purpose: str) -> ModuleType:
    """``module`` imported, or MissingExtra: '<purpose> needs <package>: pip install "d4rt-recon[<extra>]"'."""
    hint = install_hint(extra)
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingExtra(f"{purpose} needs {module.split('.')[0]}: {hint}") from None
