"""Locating the shared real data in tests (one rule: :func:`collar.samples.shared_data_dir`).

Real-data tests call :func:`require_shared` (or use the ``shared_data`` fixture of conftest.py),
which skips with a clear message where the folder or the file is absent; everything else must
work without it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from collar.samples import shared_data_dir

REPO = Path(__file__).resolve().parents[2]
EXPECTED = os.environ.get("COLLAR_SHARED_DATA") or str(REPO.parent / "shared" / "data")


def require_shared(name: str | None = None) -> Path:
    """The shared data folder (or one file in it); ``pytest.skip`` with a message when absent."""
    folder = shared_data_dir()
    if folder is None:
        pytest.skip(f"real data folder not found ({EXPECTED}): set COLLAR_SHARED_DATA to the folder with the shared DEMs")
    if name is None:
        return folder
    path = folder / name
    if not path.is_file():
        pytest.skip(f"real data file {name} not found in {folder}")
    return path
