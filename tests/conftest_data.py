"""Helpers that locate the shared real data (``../shared/data`` or ``$COLLAR_SHARED_DATA``).

Import from a test module with::

    from conftest_data import shared_data, require_shared

Real-data tests call :func:`require_shared`, which skips with a clear message where the folder
(or one file in it) is absent; everything else must work without it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Let the tests run from a plain checkout (no ``pip install -e .``): fall back to ``src/``.
try:  # pragma: no cover - depends on how the venv was set up
    import collar  # noqa: F401
except ModuleNotFoundError:  # pragma: no cover
    sys.path.insert(0, str(REPO / "src"))


def shared_data() -> Path | None:
    """The shared data folder, or None where it is absent.

    ``$COLLAR_SHARED_DATA`` where set (only that folder), otherwise ``../shared/data`` beside the
    repository.
    """
    env = os.environ.get("COLLAR_SHARED_DATA")
    folder = Path(env) if env else REPO.parent / "shared" / "data"
    return folder if folder.is_dir() else None


def require_shared(name: str) -> Path:
    """Path of one shared data file; ``pytest.skip`` with a message when it is not there."""
    folder = shared_data()
    if folder is None:
        pytest.skip(
            "real data folder not found "
            f"({os.environ.get('COLLAR_SHARED_DATA') or REPO.parent / 'shared' / 'data'}): "
            "set COLLAR_SHARED_DATA to the folder with the shared DEMs"
        )
    path = folder / name
    if not path.is_file():
        pytest.skip(f"real data file {name} not found in {folder}")
    return path
