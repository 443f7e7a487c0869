"""Which database to use, connections to it, and translation of its errors.

The database is ``--dsn``, else ``$COLLAR_DSN``, else the standard libpq ``PG*`` variables
(``PGHOST``, ``PGDATABASE``, ``PGSERVICE``), else the embedded local cluster, started if needed.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import psycopg

from collar.errors import CollarError, DatabaseError, InputError, ModelBusyError, ModelExistsError, ModelNotFoundError

#: libpq variables that name a database: any of them set means "not the embedded cluster".
PG_ENV = ("PGHOST", "PGDATABASE", "PGSERVICE", "PGPORT")


def user_database_given(dsn: str | None = None) -> bool:
    """True when the user named a database (``dsn``, ``$COLLAR_DSN`` or a libpq ``PG*`` variable),
    False when :func:`resolve_dsn` falls back to the embedded cluster."""
    return bool(dsn or os.environ.get("COLLAR_DSN") or any(os.environ.get(k) for k in PG_ENV))


def resolve_dsn(dsn: str | None = None, *, data_dir: Path | None = None, start: bool = True) -> str:
    """The connection string to use; may start the embedded cluster."""
    if dsn:
        return dsn
    if env := os.environ.get("COLLAR_DSN"):
        return env
    if user_database_given():
        return ""  # libpq reads the PG* variables itself
    from collar.db.cluster import Cluster, default_data_dir

    cluster = Cluster(data_dir or default_data_dir())
    if start:
        cluster.up()
    return cluster.url()


def connect(dsn: str, *, migrate: bool = True, autocommit: bool = False) -> psycopg.Connection:
    """Open a connection; apply pending migrations and SQL functions first unless told not to."""
    try:
        conn = psycopg.connect(dsn, autocommit=autocommit)
    except psycopg.OperationalError as exc:
        raise DatabaseError(
            f"cannot connect to the database: {str(exc).strip().splitlines()[0]}",
            hint="check --dsn / COLLAR_DSN, or omit them to use the embedded cluster",
        ) from None
    if migrate:
        from collar.db.migrate import migrate as run_migrations

        was = conn.autocommit
        conn.autocommit = False
        try:
            run_migrations(conn)
            conn.commit()
        except psycopg.Error as exc:
            conn.rollback()
            raise translate(exc) from exc
        finally:
            conn.autocommit = was
    return conn


def scalar(conn: psycopg.Connection, query: Any, params: Any = None) -> Any:
    """The first column of the first row of a query that always returns a row (an aggregate, a
    function call, ``INSERT … RETURNING``); a :class:`DatabaseError` if it returned none."""
    row = conn.execute(query, params).fetchone()
    if row is None:
        raise DatabaseError(f"query returned no row: {query!r:.120}")
    return row[0]


#: SQLSTATEs raised by sql/*.sql, mapped onto the Python hierarchy
_SQLSTATE_CLASS: dict[str, type[CollarError]] = {
    "CL001": InputError,
    "CL002": InputError,
    "CL010": ModelNotFoundError,
    "CL011": InputError,
    "CL012": ModelBusyError,
    "CL013": ModelBusyError,
}
_CONSTRAINT_CLASS: dict[str, tuple[type[CollarError], str]] = {
    "hr_model_models_name_key": (ModelExistsError, "an HR model of that name is already loaded"),
    "lr_model_models_name_key": (ModelExistsError, "an LR model of that name is already loaded"),
}


def translate(exc: psycopg.Error) -> CollarError:
    """Turn a psycopg error into the matching :class:`CollarError` (message + hint kept)."""
    diag = exc.diag
    if diag.constraint_name in _CONSTRAINT_CLASS:
        cls, msg = _CONSTRAINT_CLASS[diag.constraint_name]
        return cls(msg, hint="pass --replace to overwrite it, or choose another --name")
    sqlstate = diag.sqlstate or ""
    found = _SQLSTATE_CLASS.get(sqlstate)
    cls = found if found is not None else InputError if sqlstate.startswith(("CL", "22")) else DatabaseError
    message = diag.message_primary or str(exc).strip()
    if diag.message_detail:
        message += f" ({diag.message_detail})"
    err = cls(message, hint=diag.message_hint)
    err.sqlstate = sqlstate
    return err
