"""The built wheel works without the checkout: installed into a fresh venv outside the source
tree, it finds its SQL and migrations through importlib.resources and migrates an empty cluster."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, capture_output=True, text=True, **kw)  # type: ignore[call-overload]
    assert p.returncode == 0, f"{' '.join(map(str, cmd))}\n{p.stdout}\n{p.stderr}"
    return p


def test_wheel_in_a_fresh_venv_migrates_an_empty_cluster(tmp_path: Path) -> None:
    # build from a copy of what the Dockerfile copies: no stale build/ of the checkout in the wheel
    src = tmp_path / "src"
    for name in ("pyproject.toml", "setup.py", "README.md"):
        src.mkdir(exist_ok=True)
        shutil.copy2(REPO / name, src / name)
    for folder in ("src", "sql", "migrations"):
        shutil.copytree(REPO / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    dist = tmp_path / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)])
    (wheel,) = dist.glob("collar-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for folder in ("sql", "migrations"):
        shipped = {n.split("/")[-1] for n in names if n.startswith(f"collar/{folder}/")}
        assert shipped == {p.name for p in (REPO / folder).glob("*.sql")}, folder

    # a venv under /tmp (postgres must reach the cluster folder when we run as root), far from the checkout
    work = Path(tempfile.mkdtemp(prefix="collar-wheel-", dir="/tmp"))
    os.chmod(work, 0o755)
    venv = work / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py = venv / "bin" / "python"
    _run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)])
    # collar's dependencies come from the test venv's site-packages through a path entry (a .pth line
    # adds the folder without running the .pth files in it, so the editable checkout stays invisible);
    # installing numpy, scipy, numba & co. again would take minutes and test pip, not collar
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    (site / "collar_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PG", "COLLAR_", "VIRTUAL_ENV", "PYTHON"))}
    env["COLLAR_DATA_DIR"] = str(work / "cluster")
    where = _run([str(py), "-c", "import collar, collar.db.migrate as m; print(collar.__file__); print(m.resource_root())"],
                 cwd=work, env=env).stdout.split()
    assert all(Path(p).is_relative_to(venv) for p in where), where  # code and SQL from the wheel, not the checkout
    collar = str(venv / "bin" / "collar")
    try:
        _run([collar, "db", "up"], cwd=work, env=env)
        out = _run([collar, "db", "migrate"], cwd=work, env=env).stdout
        assert "0 migration(s)" in out  # db up migrated the empty cluster already; a second migrate is a no-op
        versions = _run([collar, "models"], cwd=work, env=env)  # a command that needs the schema
        assert versions.returncode == 0
        n = len(list((REPO / "migrations").glob("*.sql")))
        check = _run([str(py), "-c", (
            "import psycopg; from collar.db.cluster import Cluster, default_data_dir; "
            "c = psycopg.connect(Cluster(default_data_dir()).url()); "
            "print(c.execute('SELECT count(*) FROM model.schema_migrations').fetchone()[0], "
            "c.execute(\"SELECT count(*) FROM pg_proc WHERE proname = 'build_transition'\").fetchone()[0])")],
            cwd=work, env=env).stdout.split()
        assert check == [str(n), "1"]
    finally:
        subprocess.run([collar, "db", "down"], cwd=work, env=env, capture_output=True)
        subprocess.run(["rm", "-rf", str(work)])


@pytest.mark.parametrize("folder", ["sql", "migrations"])
def test_checkout_reads_the_top_level_folders(folder: str) -> None:
    """In the editable install the top-level folders stay the source of truth."""
    from collar.db.migrate import resource_root

    assert (resource_root() / folder).resolve() == (REPO / folder).resolve()
