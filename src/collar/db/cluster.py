"""The embedded local PostGIS cluster.

With no database given, collar runs its own PostgreSQL cluster from the system binaries in a
data folder, listening on a unix socket inside that folder (and on a TCP port only if asked).
PostgreSQL refuses to run as root, so when invoked as root the cluster belongs to, and runs
as, the ``postgres`` user.

Secure by default: the folder (and so the socket in it) is mode 0700, the socket itself 0700,
and ``pg_hba.conf`` admits over the socket only the cluster's owner and root (``peer``
authentication mapped onto the ``postgres`` role); TCP, when ``--listen`` turns it on, needs
the generated password (``scram-sha-256``) kept 0600 in the folder. Another local user gets
"permission denied" on the socket, and "peer authentication failed" if it got that far.

The port and listen addresses given to ``collar db up`` are remembered in ``collar.json`` in
the folder, so later commands find the cluster where it was started.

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
from typing import Any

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


#: server settings of the embedded cluster, a bulk-load cluster (given at every start, so a
#: cluster made by an earlier collar gets them at its next start). ``wal_level = minimal``
#: (which needs ``max_wal_senders = 0``): a table created or truncated in the transaction that
#: fills it is not WAL-logged row by row but synced once at commit -- a model load fills fresh
#: partitions that way (collar.db.meshes), and its COPY wrote every row twice before. The price:
#: no streaming replica or point-in-time recovery of this cluster; a server that needs those is
#: given with --dsn and keeps its own settings. ``max_parallel_maintenance_workers = 2`` lets the
#: primary-key builds sort in parallel (the GiST builds are single-process in PostgreSQL 15).
#: See docs/performance.md.
BULK_LOAD_SETTINGS = {"wal_level": "minimal", "max_wal_senders": "0", "max_parallel_maintenance_workers": "2"}

#: the file in the data folder remembering the port and listen addresses of ``collar db up``
STATE_FILE = "collar.json"
#: the generated password of the ``postgres`` role (TCP connections only), mode 0600
PASSWORD_FILE = "password"
#: name of the pg_ident map admitting the owner and root as ``postgres``
_IDENT_MAP = "collar"


def _server_user() -> str:
    """The OS user the server runs as: ``postgres`` when collar runs as root, else the caller."""
    return SUPERUSER if os.geteuid() == 0 else pwd.getpwuid(os.geteuid()).pw_name


@dataclass
class Cluster:
    """A PostgreSQL cluster in ``data_dir``, reachable on the unix socket in that folder.

    ``port`` / ``listen`` left as ``None`` mean "as remembered from the last ``up``" (else
    5439 / unix socket only).
    """

    data_dir: Path
    port: int | None = None
    listen: str | None = None  # TCP addresses to listen on; '' = unix socket only
    #: the database pg_cron keeps its jobs in (preloaded when the system has it: scheduled ETL,
    #: model.queue_pending); jobs run in any database through cron.schedule_in_database
    cron_database: str = DATABASE

    def __post_init__(self) -> None:
        self.data_dir = Path(self.data_dir).absolute()
        self._explicit = (self.port is not None, self.listen is not None)
        state = self._remembered()
        if self.port is None:
            self.port = int(state.get("port", DEFAULT_PORT))
        if self.listen is None:
            self.listen = str(state.get("listen", ""))
        if not 1 <= self.port <= 65535:
            raise ClusterError(f"port {self.port} is out of range", hint="give a port between 1024 and 65535")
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

    @property
    def password_file(self) -> Path:
        return self.data_dir / PASSWORD_FILE

    def url(self, dbname: str = DATABASE) -> str:
        """The unix-socket URL (peer authentication: no password needed by the owner)."""
        return f"postgresql://{SUPERUSER}@/{dbname}?host={self.socket_dir}&port={self.port}"

    def tcp_url(self, dbname: str = DATABASE) -> str | None:
        """The TCP URL with the generated password, or None when the cluster does not listen on TCP."""
        if not self.listen or not self.password_file.exists():
            return None
        from urllib.parse import quote

        host = self.listen.split(",")[0].strip()
        if host in ("*", "0.0.0.0", "::"):
            host = "127.0.0.1"
        if ":" in host:
            host = f"[{host}]"
        password = quote(self.password_file.read_text().strip(), safe="")
        return f"postgresql://{SUPERUSER}:{password}@{host}:{self.port}/{dbname}"

    # -- state -----------------------------------------------------------------------------
    def initialized(self) -> bool:
        return (self.pgdata / "PG_VERSION").exists()

    def running(self) -> bool:
        if not self.initialized():
            return False
        res = self._run(["pg_ctl", "status", "-D", str(self.pgdata)], check=False)
        return res.returncode == 0

    def live(self) -> dict[str, Any] | None:
        """Port, socket folder and listen addresses of the running server (from postmaster.pid)."""
        try:
            lines = (self.pgdata / "postmaster.pid").read_text().splitlines()
            return {"pid": int(lines[0]), "port": int(lines[3]), "socket_dir": lines[4], "listen": lines[5]}
        except (OSError, IndexError, ValueError):
            return None

    def status(self) -> dict[str, object]:
        running = self.running()
        live = self.live() if running else None
        if live:  # what the server really uses, whatever was asked
            self.port = int(live["port"])
            self.listen = str(live["listen"]) if live["listen"] not in ("", None) else ""
        return {
            "data_dir": str(self.data_dir),
            "initialized": self.initialized(),
            "running": running,
            "socket": str(self.socket_path),
            "port": self.port,
            "listen": self.listen,
            "url": self.url(),
            "tcp": (self.tcp_url() or "").split("@")[-1] or None,  # host:port/db, without the password
            "password_file": str(self.password_file) if self.password_file.exists() else None,
        }

    def _remembered(self) -> dict[str, Any]:
        import json

        try:
            return dict(json.loads((self.data_dir / STATE_FILE).read_text()))
        except (OSError, ValueError):
            return {}

    def _remember(self) -> None:
        import json

        path = self.data_dir / STATE_FILE
        path.write_text(json.dumps({"port": self.port, "listen": self.listen}) + "\n")
        self._own(path)

    # -- actions ---------------------------------------------------------------------------
    def up(self) -> None:
        """Initialise (once), secure, start (if stopped; restart if asked for another port or
        listen address), and make sure database + PostGIS exist."""
        if not self.initialized():
            self._init()
        changed = self._secure()
        if self.running():
            live = self.live() or {}
            port_asked, listen_asked = self._explicit
            differs = (port_asked and live.get("port") != self.port) or (
                listen_asked and (live.get("listen") or "") != (self.listen or ""))
            if differs:
                self._run(["pg_ctl", "stop", "-D", str(self.pgdata), "-m", "fast", "-w"])
            elif changed:
                self._run(["pg_ctl", "reload", "-D", str(self.pgdata)])
            else:
                self.port = int(live["port"]) if "port" in live else self.port
        if not self.running():
            self._start()
        self._remember()
        self._ensure_database()
        if self.listen:
            self._ensure_password()

    def down(self) -> None:
        if self.running():
            self._run(["pg_ctl", "stop", "-D", str(self.pgdata), "-m", "fast", "-w"])

    def _init(self) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._own(self.data_dir)
        self._run([
            "initdb", "-D", str(self.pgdata), "-U", SUPERUSER, "--auth-local=peer", "--auth-host=scram-sha-256",
            "--encoding", "UTF8", "--locale", "C.UTF-8" if _has_c_utf8() else "C",
        ])
        with open(self.pgdata / "postgresql.conf", "a") as fh:
            fh.write(
                "\n# collar embedded cluster\n"
                f"unix_socket_directories = '{self.socket_dir}'\n"
                "unix_socket_permissions = 0700\npassword_encryption = 'scram-sha-256'\n"
                "fsync = on\nshared_buffers = '256MB'\nmax_wal_size = '2GB'\n"
                "work_mem = '64MB'\nmaintenance_work_mem = '256MB'\n"
            )

    def _secure(self) -> bool:
        """Folder 0700, pg_hba/pg_ident admitting only the owner and root; True if anything changed.

        Also hardens clusters made by earlier collar versions (which said ``trust``)."""
        self.data_dir.chmod(0o700)
        owner = _server_user()
        users = sorted({owner, "root"})
        hba = ("# collar: only the cluster's owner and root, as postgres, over the socket (peer);\n"
               "# TCP (collar db up --listen) needs the password in ../password\n"
               f"local all all peer map={_IDENT_MAP}\n"
               "host all all all scram-sha-256\n")
        ident = "# collar: OS users admitted on the socket, and the role they become\n" + "".join(
            f"{_IDENT_MAP} {u} {SUPERUSER}\n" for u in users)
        changed = False
        for name, text in (("pg_hba.conf", hba), ("pg_ident.conf", ident)):
            path = self.pgdata / name
            try:
                same = path.read_text() == text
            except OSError:
                same = False
            if not same:
                path.write_text(text)
                path.chmod(0o600)
                self._own(path)
                changed = True
        return changed

    def _ensure_password(self) -> None:
        """Generate the TCP password once (0600 in the folder) and set it on the postgres role.

        Every command on a listening cluster passes here, often several at once (an ETL job's
        parallel loads): the file is published whole by one link(2), so a racing reader never sees
        it half-written, and the role is altered only when the password is new or missing. Four
        parallel ``collar load`` each running ALTER ROLE failed one with "tuple concurrently updated".
        """
        import psycopg

        created = self._publish_password()
        password = self.password_file.read_text().strip()
        with psycopg.connect(self.url("postgres"), autocommit=True) as conn:
            unset = conn.execute("SELECT rolpassword IS NULL FROM pg_authid WHERE rolname = %s", (SUPERUSER,)).fetchone()
            if not (created or (unset and unset[0])):
                return
            conn.execute("SET password_encryption = 'scram-sha-256'")
            try:
                conn.execute(psycopg.sql.SQL("ALTER ROLE {} PASSWORD {}").format(
                    psycopg.sql.Identifier(SUPERUSER), psycopg.sql.Literal(password)))
            except psycopg.errors.InternalError:  # another session set the same password just now
                pass

    def _publish_password(self) -> bool:
        """Write a new password file unless there is one; True if this call made it."""
        import secrets

        if self.password_file.exists():
            return False
        tmp = self.password_file.with_name(f".{self.password_file.name}.{os.getpid()}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(secrets.token_urlsafe(24) + "\n")
        try:
            os.link(tmp, self.password_file)
            self._own(self.password_file)
            return True
        except FileExistsError:
            return False
        finally:
            tmp.unlink()

    def _start(self) -> None:
        opts = (f"-p {self.port} -c listen_addresses='{self.listen}' -c unix_socket_permissions=0700"
                + "".join(f" -c {k}={v}" for k, v in BULK_LOAD_SETTINGS.items()) + self._cron_options())
        res = self._run(
            ["pg_ctl", "start", "-D", str(self.pgdata), "-w", "-t", "60", "-l", str(self.log_file), "-o", opts],
            check=False,
        )
        if res.returncode != 0:
            tail = self.log_file.read_text(errors="replace")[-800:] if self.log_file.exists() else res.stderr
            last = tail.strip().splitlines()[-1] if tail.strip() else res.stderr.strip()
            hint = f"see {self.log_file}"
            if "already in use" in tail or "could not bind" in tail:
                hint = "another server uses that port: collar db up --port N with a free port"
            raise ClusterError(f"the embedded PostgreSQL did not start: {last}", hint=hint)

    def _cron_options(self) -> str:
        """Preload pg_cron when installed (Debian postgresql-NN-cron). Jobs run in background
        workers, so they need neither TCP nor a password (the cluster listens on a socket only)."""
        if not (find_bindir().parent / "lib" / "pg_cron.so").exists():
            return ""
        return (" -c shared_preload_libraries=pg_cron"
                f" -c cron.database_name={self.cron_database} -c cron.use_background_workers=on")

    def _ensure_database(self) -> None:
        """Create the collar database and PostGIS. ``pg_ctl start -w`` returned once the server
        accepts connections, so a short retry covers only a server still finishing its start."""
        import psycopg

        deadline = time.monotonic() + 2.0
        while True:
            try:
                with psycopg.connect(self.url("postgres"), autocommit=True, connect_timeout=2) as conn:
                    if not conn.execute("SELECT 1 FROM pg_database WHERE datname = %s", (DATABASE,)).fetchone():
                        conn.execute(f'CREATE DATABASE "{DATABASE}"')
                break
            except psycopg.OperationalError as exc:
                if time.monotonic() > deadline:
                    raise ClusterError(
                        f"cannot connect to the embedded cluster at {self.socket_path}: "
                        f"{str(exc).strip().splitlines()[-1]}",
                        hint=f"see {self.log_file}; collar db status --data-dir {self.data_dir}",
                    ) from None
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
                st = parent.stat()
                if st.st_uid != pw.pw_uid and not st.st_mode & 0o001:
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
