"""The schema cannot drift: migrations and ``sql/`` give one schema however they were applied.

- a database migrated step by step and one migrated in one go dump identically;
- a migration applied after ``sql/`` does not lose what ``sql/`` made (its triggers): ``sql/`` runs
  again after every migration, even with an unchanged checksum;
- applying ``sql/`` again over a live schema (models, a finished run) changes nothing;
- the public SQL functions' signatures are the committed list ``tests/db/sql_signatures.txt``;
- SQL codes that Python names (``origin``) are the same on both sides.

To change a public signature on purpose, regenerate the list and commit it with the change::

    COLLAR_UPDATE_SIGNATURES=1 .venv/bin/python -m pytest tests/db/test_schema.py -k signatures
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import psycopg
import pytest

from collar.db.cluster import find_bindir
from collar.db.migrate import migrate, migrations, resource_root
from collar.mesh import ORIGIN_CROSSING, ORIGIN_HR, ORIGIN_LR, TriMesh
from collar_testing import synthetic
from collar_testing.pipeline import load_case, rings_geojson, run_case

SIGNATURES = Path(__file__).with_name("sql_signatures.txt")
REGENERATE = "COLLAR_UPDATE_SIGNATURES=1 .venv/bin/python -m pytest tests/db/test_schema.py -k signatures"
#: schemas whose functions not starting with ``_`` are collar's SQL API
PUBLIC_SCHEMAS = ("model", "hr_model", "lr_model")


def schema_dump(dsn: str) -> str:
    """``pg_dump --schema-only`` of collar's schemas, without comments and version-dependent lines."""
    out = subprocess.run(
        [str(find_bindir() / "pg_dump"), "--schema-only", "--no-owner", "--exclude-schema=public", dsn],
        capture_output=True, text=True, check=True,
    ).stdout
    return "\n".join(line for line in out.splitlines() if not line.startswith(("--", "\\restrict", "\\unrestrict")))


@pytest.fixture
def scratch_dbs(maintenance_dsn: str) -> Iterator[Callable[[str], str]]:
    """Factory of empty databases on the test cluster (dropped afterwards); returns their DSNs."""
    made: list[str] = []

    def make(name: str) -> str:
        with psycopg.connect(maintenance_dsn, autocommit=True) as admin:
            admin.execute(f"DROP DATABASE IF EXISTS {name}")
            admin.execute(f"CREATE DATABASE {name}")
        made.append(name)
        return maintenance_dsn.replace("/postgres?", f"/{name}?")

    yield make
    with psycopg.connect(maintenance_dsn, autocommit=True) as admin:
        for name in made:
            admin.execute(f"DROP DATABASE IF EXISTS {name}")


def test_step_by_step_and_one_go_give_one_schema(scratch_dbs: Callable[[str], str]) -> None:
    """One database migrated in one go, one a migration at a time: their schemas must not differ."""
    versions = [m.version for m in migrations()]
    assert len(versions) >= 2, "the test needs at least two migrations to mean something"
    one_go, steps = scratch_dbs("mig_one_go"), scratch_dbs("mig_steps")
    with psycopg.connect(one_go) as conn:
        assert migrate(conn) == versions
    with psycopg.connect(steps) as conn:
        for v in versions:
            assert migrate(conn, upto=v) == [v]
            conn.commit()
        assert migrate(conn) == []
    assert schema_dump(one_go) == schema_dump(steps)


def _root_with_extra_migration(tmp: Path, sql: str) -> Path:
    """A copy of migrations/ and sql/ with one more migration (version 9999) appended."""
    src = resource_root()
    shutil.copytree(src / "migrations", tmp / "migrations")
    shutil.copytree(src / "sql", tmp / "sql")
    (tmp / "migrations" / "9999_later_release.sql").write_text(sql)
    return tmp


def test_a_later_migration_keeps_what_sql_made(scratch_dbs: Callable[[str], str], tmp_path: Path) -> None:
    """A database upgraded by a migration that recreates tables (which drops the triggers that
    sql/ put on them, as a DROP TRIGGER does here) ends like one built in one go: sql/ is
    re-applied after the migration although its checksum did not change."""
    later = ("-- what recreating model.runs and hr_model.models would do to the triggers sql/ made\n"
             "DROP TRIGGER IF EXISTS runs_delete_selections ON model.runs;\n"
             "DROP TRIGGER IF EXISTS models_check_srid ON hr_model.models;\n")
    root = _root_with_extra_migration(tmp_path, later)
    upgraded, one_go = scratch_dbs("mig_upgraded"), scratch_dbs("mig_later_one_go")
    with psycopg.connect(upgraded) as conn:
        migrate(conn)  # today's release, sql/ applied
        conn.commit()
        assert migrate(conn, root=root) == [9999]  # the next release: one more migration
    with psycopg.connect(one_go) as conn:
        migrate(conn, root=root)
    dump = schema_dump(upgraded)
    assert "CREATE TRIGGER runs_delete_selections" in dump and "CREATE TRIGGER models_check_srid" in dump
    assert dump == schema_dump(one_go)


def test_reapplying_sql_over_a_live_schema_changes_nothing(db: psycopg.Connection, dsn: str) -> None:
    """Models loaded, a run done (its partitions and views exist): sql/ applied again is a no-op."""
    case = synthetic.annulus_case()
    load_case(db, TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
              rings_geojson(case.outer_xy, case.inner_xy))
    run_case(db, dsn)
    db.commit()
    before = schema_dump(dsn)
    assert "run_1_integrated" in before, "the live schema should hold the run's view"
    assert migrate(db, reapply_sql=True) == []
    db.commit()
    assert schema_dump(dsn) == before


def public_signatures(conn: psycopg.Connection) -> list[str]:
    """``schema.name(arguments with defaults) -> result`` of every public function, sorted."""
    rows = conn.execute(
        """SELECT n.nspname || '.' || p.proname || '(' || pg_get_function_arguments(p.oid) || ') -> '
                  || pg_get_function_result(p.oid)
             FROM pg_proc p JOIN pg_namespace n ON n.oid = p.pronamespace
            WHERE n.nspname = ANY(%s) AND p.proname NOT LIKE '\\_%%'
              AND NOT EXISTS (SELECT 1 FROM pg_depend d
                               WHERE d.objid = p.oid AND d.deptype = 'e')  -- not an extension's
            ORDER BY 1""",
        (list(PUBLIC_SCHEMAS),),
    ).fetchall()
    return [r[0] for r in rows]


def test_public_signatures_are_the_committed_list(db: psycopg.Connection) -> None:
    """A signature change is a decision: it shows as a diff of tests/db/sql_signatures.txt."""
    got = public_signatures(db)
    header = [f"# Public SQL functions of collar (schemas {', '.join(PUBLIC_SCHEMAS)}), one per line.",
              f"# Regenerate after an intended change: {REGENERATE}"]
    if os.environ.get("COLLAR_UPDATE_SIGNATURES"):
        SIGNATURES.write_text("\n".join(header + got) + "\n")
    want = [ln for ln in SIGNATURES.read_text().splitlines() if ln and not ln.startswith("#")]
    added, removed = sorted(set(got) - set(want)), sorted(set(want) - set(got))
    assert got == want, (
        "the public SQL signatures differ from tests/db/sql_signatures.txt\n"
        + "".join(f"  new/changed: {s}\n" for s in added)
        + "".join(f"  gone/changed: {s}\n" for s in removed)
        + f"If the change is intended, regenerate the list and commit it with the change:\n  {REGENERATE}"
    )


def test_origin_codes_are_one_on_both_sides(db: psycopg.Connection) -> None:
    """model.transition_points.origin admits exactly collar.mesh's ORIGIN_* codes, and its comment
    names each with its meaning."""
    check = db.execute(
        """SELECT pg_get_constraintdef(c.oid) FROM pg_constraint c
            WHERE c.conrelid = 'model.transition_points'::regclass AND c.contype = 'c'
              AND pg_get_constraintdef(c.oid) LIKE '%%origin%%'"""
    ).fetchone()[0]
    assert {int(v) for v in re.findall(r"\d+", check)} == {ORIGIN_HR, ORIGIN_LR, ORIGIN_CROSSING}, check
    comment = db.execute("SELECT col_description('model.transition_points'::regclass, "
                         "(SELECT attnum FROM pg_attribute WHERE attrelid = 'model.transition_points'::regclass "
                         "AND attname = 'origin'))").fetchone()[0]
    for code, word in ((ORIGIN_HR, "HR"), (ORIGIN_LR, "LR"), (ORIGIN_CROSSING, "crossing")):
        assert f"{code} {word}" in comment, comment
