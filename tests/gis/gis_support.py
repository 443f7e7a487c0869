"""Shared by the client tests: the demo run's facts and how to call the real clients."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass(frozen=True)
class Demo:
    url: str
    out: Path
    report: dict
    run_id: int
    srid: int
    conninfo: dict


def client_missing(what: str) -> None:
    """A real client is absent: fail (make test installs them) and say how to get it."""
    pytest.fail(f"{what} is not installed: run `bash .ci/install-clients.sh` (make test does)", pytrace=False)


def collar_cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("collar")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, env={**os.environ, **(env or {})})


def which(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        client_missing(tool)
    return str(path)
