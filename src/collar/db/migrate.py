"""Schema migrations and SQL functions.

``migrations/NNNN_what.sql`` are versioned, ordered and immutable: each is applied once, in one
transaction with its record in ``model.schema_migrations``. Then every ``sql/*.sql`` file
(``CREATE OR REPLACE``, one concern per file: functions, and the triggers they put on tables) is
applied when a migration was applied just now, or when their combined checksum changed, or when
asked (``reapply_sql``). After a migration they must run again even with an unchanged checksum: a
migration that recreates a table drops the triggers ``sql/`` put on it. Otherwise they are skipped,
so routine commands never take locks on busy tables.

Applying ``sql/`` is idempotent: over a live schema it changes nothing
(``tests/db/test_schema.py`` checks both properties with ``pg_dump --schema-only``).
"""

from __future__ import annotations

import hashlib
import importlib.resources
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import psycopg

from collar.db.connect import scalar
from collar.errors import DatabaseError

log = logging.getLogger(__name__)

_MIGRATION_NAME = re.compile(r"^(\d{4})_([a-z0-9_]+)\.sql$")
# any constant will do: serialises concurrent migrators (workers starting together)
_LOCK_KEY = 0x636F6C6C6172


def resource_root() -> Path:
    """The folder holding ``migrations/`` and ``sql/``.

    An installed wheel carries them inside the package (``collar/sql``, ``collar/migrations``,
    put there by setup.py), found through importlib.resources; an editable install reads the
    top-level folders of the checkout, their source of truth. ``COLLAR_SQL_ROOT`` overrides both
    (to try SQL from another tree).
    """
    if env := os.environ.get("COLLAR_SQL_ROOT"):
        return Path(env)
    installed = importlib.resources.files("collar")
    if isinstance(installed, Path) and (installed / "migrations").is_dir() and (installed / "sql").is_dir():
        return installed
    for parent in Path(__file__).resolve().parents:
        if (parent / "migrations").is_dir() and (parent / "sql").is_dir() and (parent / "pyproject.toml").is_file():
            return parent
    raise DatabaseError("cannot find collar's migrations/ and sql/ folders",
                        hint="reinstall collar (pip install collar), or set COLLAR_SQL_ROOT to a collar source tree")


@dataclass(frozen=True)
class Migration:
    version: int
    name: str
    path: Path

    @property
    def sql(self) -> str:
        return self.path.read_text()

    @property
    def checksum(self) -> str:
        return hashlib.sha256(self.path.read_bytes()).hexdigest()


def migrations(root: Path | None = None) -> list[Migration]:
    folder = (root or resource_root()) / "migrations"
    found = []
    for path in sorted(folder.glob("*.sql")):
        m = _MIGRATION_NAME.match(path.name)
        if not m:
            raise DatabaseError(f"migration file name {path.name!r} is not NNNN_name.sql")
        found.append(Migration(int(m.group(1)), m.group(2), path))
    versions = [m.version for m in found]
    if len(set(versions)) != len(versions):
        raise DatabaseError("two migrations share a version number")
    return found


def sql_files(root: Path | None = None) -> list[Path]:
    return sorted(((root or resource_root()) / "sql").glob("*.sql"))


def migrate(conn: psycopg.Connection, *, upto: int | None = None, root: Path | None = None,
            reapply_sql: bool = False) -> list[int]:
    """Apply pending migrations (up to ``upto``), then ``sql/`` when needed (see the module docstring).

    With ``upto`` the SQL functions are not applied: they are written for the newest schema.
    ``reapply_sql`` applies them even when nothing changed. Runs in its own transaction on
    ``conn``; returns the versions applied now.
    """
    applied_now: list[int] = []
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (_LOCK_KEY,))
        # only when missing: even IF NOT EXISTS needs CREATE privileges, which the collar roles
        # (reader, writer, worker) lack; they can still check that nothing is pending
        if scalar(conn, "SELECT to_regnamespace('model') IS NULL"):
            conn.execute("CREATE SCHEMA model")
        if scalar(conn, "SELECT to_regclass('model.schema_migrations') IS NULL"):
            conn.execute(
                """CREATE TABLE model.schema_migrations (
                     version integer PRIMARY KEY,
                     name text NOT NULL,
                     checksum text NOT NULL,
                     applied_at timestamptz NOT NULL DEFAULT now())"""
            )
        done = {v: c for v, c in conn.execute("SELECT version, checksum FROM model.schema_migrations")}
        for mig in migrations(root):
            if upto is not None and mig.version > upto:
                break
            if mig.version in done:
                if done[mig.version] != mig.checksum:
                    raise DatabaseError(
                        f"migration {mig.path.name} changed after it was applied",
                        hint="migrations are immutable: add a new migration instead of editing an applied one",
                    )
                continue
            log.info("applying migration %s", mig.path.name)
            conn.execute(mig.sql)
            conn.execute(
                "INSERT INTO model.schema_migrations (version, name, checksum) VALUES (%s, %s, %s)",
                (mig.version, mig.name, mig.checksum),
            )
            applied_now.append(mig.version)
        if upto is None:
            _apply_sql_functions(conn, root, force=reapply_sql or bool(applied_now))
    return applied_now


def _apply_sql_functions(conn: psycopg.Connection, root: Path | None, *, force: bool) -> None:
    """Apply every ``sql/*.sql`` file when ``force`` or when their combined checksum changed."""
    files = sql_files(root)
    digest = hashlib.sha256(b"".join(p.name.encode() + p.read_bytes() for p in files)).hexdigest()
    if scalar(conn, "SELECT to_regclass('model.sql_functions_state') IS NULL"):
        conn.execute("CREATE TABLE model.sql_functions_state (checksum text NOT NULL)")
    row = conn.execute("SELECT checksum FROM model.sql_functions_state").fetchone()
    if row and row[0] == digest and not force:
        return
    for path in files:
        log.info("applying %s", path.name)
        try:
            conn.execute(path.read_text())
        except psycopg.Error as exc:
            raise DatabaseError(f"sql/{path.name} failed to apply: {exc}") from exc
    # the layer views of existing models and runs, re-made over the new functions (sql/layers.sql)
    conn.execute("SELECT model.refresh_layers()")
    conn.execute("DELETE FROM model.sql_functions_state")
    conn.execute("INSERT INTO model.sql_functions_state VALUES (%s)", (digest,))


def pending(conn: psycopg.Connection, root: Path | None = None) -> list[Migration]:
    exists = scalar(conn, "SELECT to_regclass('model.schema_migrations') IS NOT NULL")
    done = set()
    if exists:
        done = {v for (v,) in conn.execute("SELECT version FROM model.schema_migrations")}
    return [m for m in migrations(root) if m.version not in done]
