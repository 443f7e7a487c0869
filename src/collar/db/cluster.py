"""The embedded local PostGIS cluster.

With no database given, collar runs its own PostgreSQL cluster from the system binaries in a
data folder, listening on a unix socket inside that folder (and on a TCP port only if asked).
PostgreSQL refuses to run as root, so when invoked as root the cluster belongs to, and runs
as, the ``postgres`` user.

The folder is ``--data-dir`` / ``$COLLAR_DATA_DIR`` if given, else
``$XDG_DATA_HOME/collar/cluster`` (``~/.local/share/collar/cluster``) for normal users and
``/var/lib/collar/cluster`` for root (root's home is not readable by ``postgres``).
"""

from __future__ import annotations

import os
import pwd
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from collar.errors import ClusterError

DATABASE = "collar"
SUPERUSER = "postgres"
DEFAULT_PORT = 5439


def default_data_dir() -> Path:
    if env := os.environ.get("COLLAR_DATA_DIR"):
        return Path(env)
    if os.geteuid() == 0:
        return Path("/var/lib/collar/cluster")
    base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "collar" / "cluster"


def find_bindir() -> Path:
    """The bin directory of the newest installed PostgreSQL that has PostGIS next to it."""
    candidates: list[Path] = []
    if env := os.environ.get("COLLAR_PG_BINDIR"):
        candidates.append(Path(env))
    root = Path("/usr/lib/postgresql")
    if root.is_dir():
        versions = sorted((p for p in root.iterdir() if p.name.isdigit()), key=lambda p: int(p.name), reverse=True)
        candidates += [v / "bin" for v in versions]
    if pg_config := shutil.which("pg_config"):
        out = subprocess.run([pg_config, "--bindir"], capture_output=True, text=True).stdout.strip()
        if out:
            candidates.append(Path(out))
    for bindir in candidates:
        if (bindir / "pg_ctl").exists() and _has_postgis(bindir):
            return bindir
    raise ClusterError(
        "no PostgreSQL installation with PostGIS found",
        hint="install them (Debian: apt-get install postgresql postgresql-15-postgis-3), or give --dsn",
    )


def _has_postgis(bindir: Path) -> bool:
    major = bindir.parent.name
    return Path(f"/usr/share/postgresql/{major}/extension/postgis.control").exists() or any(
        Path(bindir.parent).glob("share/extension/postgis.control")
    )


@dataclass
class Cluster:
    """A PostgreSQL cluster in ``data_dir``, reachable on the unix socket in that folder."""

    data_dir: Path
    port: int = DEFAULT_PORT
    listen: str = ""  # TCP addresses to listen on; '' = unix socket only
    #: the database pg_cron keeps its jobs in (preloaded when the system has it: scheduled ETL,
    #: model.queue_pending); jobs run in any database through cron.schedule_in_database
    cron_database: str = DATABASE

    def __post_init__(self) -> None:
        self.data_dir = Path(self.data_dir).absolute()
        if len(str(self.socket_path)) > 100:
            raise ClusterError(
                f"data folder path is too long for a unix socket ({len(str(self.socket_path))} chars)",
                hint="choose a shorter --data-dir",
            )

    # -- locations -------------------------------------------------------------------------
    @property
    def pgdata(self) -> Path:
        return self.data_dir / "pgdata"

    @property
    def socket_dir(self) -> Path:
        return self.data_dir

    @property
    def socket_path(self) -> Path:
        return self.socket_dir / f".s.PGSQL.{self.port}"

    @property
    def log_file(self) -> Path:
        return self.data_dir / "postgresql.log"

    def url(self, dbname: str = DATABASE) -> str:
        return f"postgresql://{SUPERUSER}@/{dbname}?host={self.socket_dir}&port={self.port}"

    # -- state -----------------------------------------------------------------------------
    def initialized(self) -> bool:
        return (self.pgdata / "PG_VERSION").exists()

    def running(self) -> bool:
        if not self.initialized():
            return False
        res = self._run(["pg_ctl", "status", "-D", str(self.pgdata)], check=False)
        return res.returncode == 0

    def status(self) -> dict[str, object]:
        return {
            "data_dir": str(self.data_dir),
            "initialized": self.initialized(),
            "running": self.running(),
            "socket": str(self.socket_path),
            "port": self.port,
            "url": self.url(),
        }

    # -- actions ---------------------------------------------------------------------------
    def up(self) -> None:
        """Initialise (once), start (if stopped), and make sure database + PostGIS exist."""
        if not self.initialized():
            self._init()
        if not self.running():
            self._start()
        self._ensure_database()

    def down(self) -> None:
        if self.running():
            self._run(["pg_ctl", "stop", "-D", str(self.pgdata), "-m", "fast", "-w"])

    def _init(self) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._own(self.data_dir)
        self._run([
            "initdb", "-D", str(self.pgdata), "-U", SUPERUSER, "-A", "trust",
            "--encoding", "UTF8", "--locale", "C.UTF-8" if _has_c_utf8() else "C",
        ])
        with open(self.pgdata / "postgresql.conf", "a") as fh:
            fh.write(
                "\n# collar embedded cluster\n"
                f"unix_socket_directories = '{self.socket_dir}'\n"
                "fsync = on\nshared_buffers = '256MB'\nmax_wal_size = '2GB'\n"
                "work_mem = '64MB'\nmaintenance_work_mem = '256MB'\n"
            )

    def _start(self) -> None:
        opts = f"-p {self.port} -c listen_addresses='{self.listen}'" + self._cron_options()
        res = self._run(
            ["pg_ctl", "start", "-D", str(self.pgdata), "-w", "-t", "60", "-l", str(self.log_file), "-o", opts],
            check=False,
        )
        if res.returncode != 0:
            tail = self.log_file.read_text(errors="replace")[-800:] if self.log_file.exists() else res.stderr
            raise ClusterError(f"the embedded PostgreSQL did not start: {tail.strip().splitlines()[-1] if tail.strip() else res.stderr}")

    def _cron_options(self) -> str:
        """Preload pg_cron when installed (Debian postgresql-NN-cron). Jobs run in background
        workers, so they need neither TCP nor a password (the cluster listens on a socket only)."""
        if not (find_bindir().parent / "lib" / "pg_cron.so").exists():
            return ""
        return (" -c shared_preload_libraries=pg_cron"
                f" -c cron.database_name={self.cron_database} -c cron.use_background_workers=on")

    def _ensure_database(self) -> None:
        import psycopg

        deadline = time.monotonic() + 30
        while True:
            try:
                with psycopg.connect(self.url("postgres"), autocommit=True) as conn:
                    if not conn.execute("SELECT 1 FROM pg_database WHERE datname = %s", (DATABASE,)).fetchone():
                        conn.execute(f'CREATE DATABASE "{DATABASE}"')
                break
            except psycopg.OperationalError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute("CREATE EXTENSION IF NOT EXISTS postgis")

    # -- running as the right user -----------------------------------------------------------
    def _own(self, path: Path) -> None:
        if os.geteuid() == 0:
            pw = pwd.getpwnam(SUPERUSER)
            os.chown(path, pw.pw_uid, pw.pw_gid)
            # postgres must be able to reach the folder through its parents
            for parent in path.parents:
                mode = parent.stat().st_mode
                if not mode & 0o001:
                    raise ClusterError(
                        f"{parent} is not traversable by the postgres user",
                        hint="choose a --data-dir outside private folders, e.g. under /var/lib or /tmp",
                    )

    def _run(self, argv: list[str], check: bool = True) -> subprocess.CompletedProcess[str]:
        bindir = find_bindir()
        cmd = [str(bindir / argv[0]), *argv[1:]]
        if os.geteuid() == 0:
            cmd = ["runuser", "-u", SUPERUSER, "--", *cmd]
        res = subprocess.run(cmd, capture_output=True, text=True, cwd="/")
        if check and res.returncode != 0:
            raise ClusterError(f"{argv[0]} failed: {(res.stderr or res.stdout).strip().splitlines()[-1:]}")
        return res


def _has_c_utf8() -> bool:
    return Path("/usr/lib/locale/C.utf8").exists() or Path("/usr/lib/locale/C.UTF-8").exists()
