"""The embedded cluster and the migrations, against real PostgreSQL + PostGIS."""

from __future__ import annotations

import subprocess

import psycopg
import pytest

from collar.db.cluster import find_bindir
from collar.db.migrate import migrate, migrations, pending


def test_template_database_is_fully_migrated(db: psycopg.Connection) -> None:
    assert pending(db) == []
    versions = [v for (v,) in db.execute("SELECT version FROM model.schema_migrations ORDER BY 1")]
    assert versions == [m.version for m in migrations()]
    schemas = {s for (s,) in db.execute("SELECT nspname FROM pg_namespace")}
    assert {"hr_model", "lr_model", "model"} <= schemas


def test_migrate_twice_is_a_noop(db: psycopg.Connection) -> None:
    assert migrate(db) == []
    db.commit()
    assert migrate(db) == []


def _schema_dump(dsn: str) -> str:
    out = subprocess.run(
        [str(find_bindir() / "pg_dump"), "--schema-only", "--no-owner", "--exclude-schema=public", dsn],
        capture_output=True, text=True, check=True,
    ).stdout
    return "\n".join(line for line in out.splitlines() if not line.startswith(("--", "\\restrict", "\\unrestrict")))


def test_fresh_and_incremental_migration_end_identical(maintenance_dsn: str) -> None:
    """One database migrated in one go, one step by step: their schemas must not differ."""
    all_versions = [m.version for m in migrations()]
    assert len(all_versions) >= 2, "the test needs at least two migrations to mean something"
    dsns = {}
    with psycopg.connect(maintenance_dsn, autocommit=True) as admin:
        for name in ("mig_fresh", "mig_steps"):
            admin.execute(f"DROP DATABASE IF EXISTS {name}")
            admin.execute(f"CREATE DATABASE {name}")
            dsns[name] = maintenance_dsn.replace("/postgres?", f"/{name}?")
    try:
        with psycopg.connect(dsns["mig_fresh"]) as conn:
            migrate(conn)
        with psycopg.connect(dsns["mig_steps"]) as conn:
            for v in all_versions:
                assert migrate(conn, upto=v) == [v]
                conn.commit()
            migrate(conn)
        assert _schema_dump(dsns["mig_fresh"]) == _schema_dump(dsns["mig_steps"])
    finally:
        with psycopg.connect(maintenance_dsn, autocommit=True) as admin:
            for name in dsns:
                admin.execute(f"DROP DATABASE IF EXISTS {name}")


def test_edited_migration_is_refused(db: psycopg.Connection) -> None:
    from collar.errors import DatabaseError

    db.execute("UPDATE model.schema_migrations SET checksum = 'x' WHERE version = 1")
    db.commit()
    with pytest.raises(DatabaseError, match="changed after it was applied"):
        migrate(db)


def test_unknown_srid_raises_cl001(db: psycopg.Connection) -> None:
    with pytest.raises(psycopg.Error) as info:
        db.execute("INSERT INTO hr_model.models (name, srid) VALUES ('x', 999999)")
    assert info.value.diag.sqlstate == "CL001"
    assert info.value.diag.message_hint
    assert info.value.diag.message_detail


def test_missing_model_raises_cl010(db: psycopg.Connection) -> None:
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT model._model_id('lr', 'nope')")
    assert info.value.diag.sqlstate == "CL010"
    assert "collar load lr" in info.value.diag.message_hint
