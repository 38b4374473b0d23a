"""Install a built wheel into a fresh venv whose PATH has no Rust toolchain and run it:
one geometry call (a random Sim(3) recovered by the Rust core) and, unless --geometry-only,
``d4rt demo`` on the embedded model.

    python .ci/smoke_wheel.py dist/d4rt-*.whl [--geometry-only] [--venv DIR]

--geometry-only installs the wheel without dependencies plus numpy: for platforms that PyPI
has no torch wheel for (musllinux, macOS x86_64), where only ``d4rt.geometry`` can run.
Used by .ci/run and .github/workflows/release.yml; exits non-zero on any failure.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

GEOMETRY_CHECK = """
import numpy as np
import d4rt.geometry as g
rng = np.random.default_rng(0)
src = rng.normal(size=(4, 64, 3))
q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
rotation = q * np.sign(np.linalg.det(q))
dst = 2.5 * src @ rotation.T + np.array([1.0, -2.0, 0.5])
fit = g.umeyama(src, dst)
assert np.allclose(fit.scale, 2.5) and np.allclose(fit.rotation, rotation), fit
assert "torch" not in __import__("sys").modules, "d4rt.geometry imported torch"
print("geometry ok:", g.__name__, "from", g.__file__)
"""


def without_cargo(path: str) -> str:
    """PATH without the folders that hold cargo or rustc."""
    keep = [p for p in path.split(os.pathsep)
            if p and not any((Path(p) / f"{tool}{ext}").exists()
                             for tool in ("cargo", "rustc") for ext in ("", ".exe"))]
    return os.pathsep.join(keep)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("wheel", type=Path)
    parser.add_argument("--geometry-only", action="store_true")
    parser.add_argument("--venv", type=Path, help="venv folder (default: a temporary one, removed after)")
    args = parser.parse_args()
    if not args.wheel.is_file():
        parser.error(f"wheel {str(args.wheel)!r} does not exist")
    with tempfile.TemporaryDirectory(prefix="d4rt-smoke-") as scratch:
        return smoke(args.wheel.resolve(), args.venv or Path(scratch) / "venv", Path(scratch) / "work",
                     args.geometry_only)


def smoke(wheel: Path, root: Path, work: Path, geometry_only: bool) -> int:
    """Install ``wheel`` into a new venv at ``root`` and run the checks from ``work``."""
    venv.create(root, with_pip=True, clear=True)
    bindir = root / ("Scripts" if os.name == "nt" else "bin")
    python = str(bindir / "python")
    env = {**os.environ, "PATH": os.pathsep.join([str(bindir), without_cargo(os.environ.get("PATH", ""))])}
    env.pop("CARGO_HOME", None)
    env.pop("PYTHONPATH", None)
    assert shutil.which("cargo", path=env["PATH"]) is None, "cargo is still on PATH"
    work.mkdir(parents=True)  # away from any source checkout

    def run(*cmd: str) -> None:
        print("+", " ".join(cmd), flush=True)
        subprocess.run(cmd, env=env, cwd=work, check=True)

    pip = [python, "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    if geometry_only:
        run(*pip, "numpy")
        run(*pip, "--no-deps", str(wheel))
    else:
        run(*pip, str(wheel))
    run(python, "-c", GEOMETRY_CHECK)
    if not geometry_only:
        d4rt = shutil.which("d4rt", path=str(bindir))  # the console script (d4rt.exe on Windows)
        assert d4rt, f"the wheel installed no d4rt command into {bindir}"
        run(d4rt, "demo", "-o", str(work / "demo"), "--quiet")
        if not (work / "demo" / "reconstruction.npz").is_file():
            print("d4rt demo wrote no reconstruction.npz", file=sys.stderr)
            return 1
    print("wheel smoke test passed:", wheel.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
