"""The embedded cluster admits only its owner (and root): another OS user is refused.

Runs as root (like the rest of the suite), trying the test cluster as ``nobody`` through
``runuser``; ``--listen`` and the remembered port are tried on a second, small cluster.
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psycopg
import pytest

from collar.db.cluster import Cluster, find_bindir

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("runuser") is None,
                                reason="needs root and runuser to act as another OS user")

COLLAR = [sys.executable, "-m", "collar.cli"]


def _as_nobody(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["runuser", "-u", "nobody", "--", *argv], capture_output=True, text=True, timeout=30,
                          cwd="/")


def _psql() -> str:
    return str(find_bindir() / "psql")


def _test_cluster() -> Cluster:
    """The session's test cluster (tests/conftest.py), found from its socket folder and port."""
    import tempfile

    folders = sorted(Path(tempfile.gettempdir()).glob(f"collar-test-{os.getpid()}"))
    assert folders, "the test cluster of this session"
    return Cluster(folders[0], port=5440)


def test_socket_folder_and_socket_closed_to_others() -> None:
    c = _test_cluster()
    for path in (c.data_dir, c.socket_path):
        mode = stat.S_IMODE(os.stat(path).st_mode)
        assert mode & 0o077 == 0, f"{path} is mode {oct(mode)}"
    hba = (c.pgdata / "pg_hba.conf").read_text()
    rules = [ln.split() for ln in hba.splitlines() if ln.strip() and not ln.startswith("#")]
    assert rules and all(r[-1] != "trust" and "trust" not in r for r in rules), hba
    assert {r[0] for r in rules} <= {"local", "host"}


def test_other_os_user_is_refused_on_the_socket() -> None:
    c = _test_cluster()
    res = _as_nobody(_psql(), f"host={c.socket_dir} port={c.port} user=postgres dbname=postgres", "-c", "SELECT 1")
    assert res.returncode != 0
    assert "Permission denied" in res.stderr, res.stderr


def test_other_os_user_is_refused_by_peer_auth_even_with_the_socket_open() -> None:
    """Second line of defence: were the folder and socket opened by hand, pg_hba still says no."""
    c = _test_cluster()
    modes = {p: stat.S_IMODE(os.stat(p).st_mode) for p in (c.data_dir, c.socket_path)}
    try:
        os.chmod(c.data_dir, 0o711)
        os.chmod(c.socket_path, 0o777)
        for user in ("postgres", "nobody"):
            res = _as_nobody(_psql(), f"host={c.socket_dir} port={c.port} user={user} dbname=postgres", "-c",
                             "COPY (SELECT 1) TO PROGRAM 'id'")
            assert res.returncode != 0
            assert "Peer authentication failed" in res.stderr, res.stderr
    finally:
        for path, mode in modes.items():
            os.chmod(path, mode)


def test_owner_root_is_admitted(maintenance_dsn: str) -> None:
    with psycopg.connect(maintenance_dsn) as conn:
        assert conn.execute("SELECT current_user").fetchone()[0] == "postgres"


@pytest.fixture(scope="module")
def listening_cluster():
    folder = Path(tempfile.mkdtemp(prefix="collar-sec-"))
    os.chmod(folder, 0o755)
    env = {**os.environ, "COLLAR_DATA_DIR": str(folder / "c")}
    env.pop("COLLAR_DSN", None)
    res = subprocess.run([*COLLAR, "db", "up", "--port", "5497", "--listen", "127.0.0.1"], env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    yield folder / "c", env, res
    subprocess.run([*COLLAR, "db", "down"], env=env, capture_output=True, timeout=60)
    shutil.rmtree(folder, ignore_errors=True)


def test_listen_generates_a_private_password(listening_cluster) -> None:
    folder, env, up = listening_cluster
    password_file = folder / "password"
    assert str(password_file) in up.stderr  # db up says where it is
    assert stat.S_IMODE(os.stat(password_file).st_mode) == 0o600
    url = subprocess.run([*COLLAR, "db", "url"], env=env, capture_output=True, text=True, check=True).stdout.strip()
    password = password_file.read_text().strip()
    assert url == f"postgresql://postgres:{password}@127.0.0.1:5497/collar"
    ok = _as_nobody(_psql(), url, "-Atc", "SELECT current_user")  # anyone with the password may connect
    assert ok.returncode == 0 and ok.stdout.strip() == "postgres", ok.stderr
    for bad in ("postgresql://postgres:wrong@127.0.0.1:5497/collar", "postgresql://postgres@127.0.0.1:5497/collar"):
        res = _as_nobody(_psql(), bad, "-w", "-c", "SELECT 1")
        assert res.returncode != 0
        assert "password authentication failed" in res.stderr or "no password supplied" in res.stderr, res.stderr


def test_port_and_listen_are_remembered(listening_cluster) -> None:
    folder, env, _ = listening_cluster
    import json

    res = subprocess.run([*COLLAR, "db", "status"], env=env, capture_output=True, text=True, timeout=30)
    status = json.loads(res.stdout)
    assert res.returncode == 0 and status["port"] == 5497 and status["listen"] == "127.0.0.1"
    assert status["socket"].endswith(".s.PGSQL.5497")
    t = time.monotonic()
    res = subprocess.run([*COLLAR, "models"], env=env, capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert time.monotonic() - t < 10


def test_parallel_commands_on_a_listening_cluster_all_succeed(listening_cluster) -> None:
    """Each command makes sure the TCP password is set; four parallel loads once failed one with a
    traceback ("tuple concurrently updated" from four ALTER ROLEs)."""
    folder, env, _ = listening_cluster
    procs = [subprocess.Popen([*COLLAR, "models"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(8)]
    outs = [(p.wait(timeout=60), p.stderr.read() if p.stderr else "") for p in procs]
    assert [code for code, _ in outs] == [0] * 8, outs
    assert not any("Traceback" in err for _, err in outs)


def test_connection_failure_is_one_line_and_fast() -> None:
    t = time.monotonic()
    res = subprocess.run([*COLLAR, "models", "--dsn", "postgresql://postgres@127.0.0.1:1/collar"],
                         capture_output=True, text=True, timeout=30)
    elapsed = time.monotonic() - t
    assert res.returncode == 3
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("collar: error: cannot connect to the database") and "hint:" in lines[0]
    assert elapsed < 5.0, elapsed  # a refusal, not the 30 s wait it once was (bounds a hang, not a speed)


def test_bad_port_is_a_usage_error() -> None:
    res = subprocess.run([*COLLAR, "db", "up", "--port", "99999"], capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "Traceback" not in res.stderr and "99999" in res.stderr
