"""Running the ``collar`` command line as a user does: a subprocess, with the test database."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def collar(*args: str | Path, dsn: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """`python -m collar.cli ARGS --dsn DSN`, with no other database named in the environment."""
    env = {k: v for k, v in os.environ.items() if k not in ("COLLAR_DSN", "PGHOST", "PGDATABASE", "PGSERVICE", "PGPORT")}
    return subprocess.run([sys.executable, "-m", "collar.cli", *map(str, args), "--dsn", dsn],
                          capture_output=True, text=True, timeout=timeout, env=env)
