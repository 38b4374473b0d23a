"""Where the tests find ../shared (the sample videos and the OpenD4RT fixture):
``$D4RT_SHARED`` or the folder beside the repository. Tests that need it skip without it."""

import os
from pathlib import Path

import pytest

SHARED = Path(os.environ.get("D4RT_SHARED", Path(__file__).resolve().parents[2] / "shared"))


def opend4rt_fixture_dir() -> Path:
    """The OpenD4RT fixture folder (skips the calling test when it is absent)."""
    folder = SHARED / "fixtures" / "opend4rt"
    if not (folder / "opend4rt_tiny_state_dict.safetensors").is_file():
        pytest.skip(f"OpenD4RT fixture not found in {folder} (set D4RT_SHARED)")
    return folder
