"""The embedded cluster and the migrations, against real PostgreSQL + PostGIS."""

from __future__ import annotations

import psycopg
import pytest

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


def test_embedded_cluster_runs_as_a_bulk_load_cluster(db: psycopg.Connection) -> None:
    """The embedded cluster (the tests run on one) gets collar.db.cluster.BULK_LOAD_SETTINGS at its
    start: a load's fresh partitions are then synced once at commit instead of WAL-logged row by row."""
    from collar.db.cluster import BULK_LOAD_SETTINGS

    for key, value in BULK_LOAD_SETTINGS.items():
        assert db.execute(f"SHOW {key}").fetchone()[0] == value, key
    assert BULK_LOAD_SETTINGS["wal_level"] == "minimal"
