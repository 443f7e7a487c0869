"""The staged load (collar.db.meshes.load_mesh): tables filled and committed unattached, indexed on
two connections at once, then published in one transaction. No reader sees a model before all of
it is there, a failure at any point leaves nothing, and tables of a killed load are swept.

The two-connection path is taken from ``PARALLEL_MIN_FACES`` faces on; these tests lower it so
their small meshes take it too.
"""

from __future__ import annotations

from urllib.parse import quote

import numpy as np
import psycopg
import pytest
from psycopg import sql

from collar.db import meshes
from collar.db.connect import connect
from collar.db.meshes import export_mesh, load_mesh
from collar.errors import CollarError
from collar.mesh import TriMesh

SRID = 25832


def _grid(n: int, z: float = 0.0) -> TriMesh:
    xs, ys = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    v = np.column_stack([500000.0 + xs.ravel(), 5820000.0 + ys.ravel(), np.full(n * n, z)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return TriMesh(v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]))


def _as_role(dsn: str, role: str) -> str:
    return f"{dsn}&options={quote(f'-c role={role}')}"


def _staged_tables(db: psycopg.Connection, kind: str = "lr") -> list[str]:
    db.rollback()
    rows = db.execute("SELECT c.relname FROM pg_class c WHERE c.relnamespace = %s::regnamespace "
                      "AND c.relkind = 'r' AND c.relname ~ '_m[0-9]+$' ORDER BY 1", (f"{kind}_model",)).fetchall()
    return [r[0] for r in rows]


def _advisory_locks(db: psycopg.Connection) -> int:
    return int(db.execute("SELECT count(*) FROM pg_locks WHERE locktype = 'advisory'").fetchone()[0])


@pytest.fixture
def parallel(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(meshes, "PARALLEL_MIN_FACES", 0)


def test_parallel_load_as_the_writer_role_round_trips_with_the_indexes_of_a_serial_one(
        dsn: str, db: psycopg.Connection, parallel: None) -> None:
    """The second connection takes the caller's role (here given by ``options=-c role=``), and
    the model gets the keys, checks and indexes a one-connection load gives it."""
    mesh = _grid(30)
    with connect(_as_role(dsn, "collar_writer")) as writer:
        info = load_mesh(writer, "lr", mesh, "par", srid=SRID)
    back = export_mesh(db, "lr", "par")
    assert (back.vertices == mesh.vertices).all() and (back.faces == mesh.faces).all()
    faces, points = f"lr_model.faces_m{info.model_id}", f"lr_model.points_m{info.model_id}"
    owner = db.execute("SELECT tableowner FROM pg_tables WHERE schemaname = 'lr_model' AND tablename = %s",
                       (f"faces_m{info.model_id}",)).fetchone()[0]
    assert owner == "collar_writer"
    constraints = {(r[0], r[1]) for r in db.execute(
        "SELECT conrelid::regclass::text, contype FROM pg_constraint WHERE conrelid IN (%s::regclass, %s::regclass)",
        (faces, points))}
    assert {(faces, "p"), (points, "p"), (faces, "c"), (points, "c"), (faces, "f"), (points, "f")} <= constraints
    indexes = {r[0] for r in db.execute("SELECT indexrelid::regclass::text FROM pg_index WHERE indrelid = %s::regclass", (faces,))}
    assert {f"lr_model.faces_m{info.model_id}_pkey", f"lr_model.faces_m{info.model_id}_geom_idx",
            f"lr_model.faces_m{info.model_id}_layer_geom_idx"} <= indexes
    stats = db.execute("SELECT count(*) FROM pg_stats WHERE schemaname = 'lr_model' AND tablename = %s",
                       (f"faces_m{info.model_id}",)).fetchone()[0]
    assert stats > 0  # analysed before it was published
    assert _staged_tables(db) == sorted([f"faces_m{info.model_id}", f"points_m{info.model_id}"])
    assert _advisory_locks(db) == 0


@pytest.mark.parametrize("table", ["points", "faces"])
def test_failure_during_the_index_phase_leaves_no_trace(db: psycopg.Connection, parallel: None,
                                                        monkeypatch: pytest.MonkeyPatch, table: str) -> None:
    """An index build failing after its table was committed (a points' build runs on the second
    connection while the faces are copied, which it then cancels; a faces' one on either): no
    registry row, no table, no lock is left, the model it was to replace is untouched, and the
    name loads again."""
    first = load_mesh(db, "lr", _grid(6), "idx", srid=SRID)
    steps = meshes.index_steps

    def failing(*args: object, **kwargs: object) -> list:
        return [*steps(*args, **kwargs), (table, sql.SQL("SELECT 1 / (SELECT count(*) - count(*) FROM pg_class)"), 1.0)]  # type: ignore[arg-type]

    monkeypatch.setattr(meshes, "index_steps", failing)
    with pytest.raises(CollarError, match="division by zero"):
        load_mesh(db, "lr", _grid(12), "idx", srid=SRID, replace=True)
    db.rollback()
    assert db.execute("SELECT model_id, n_faces FROM lr_model.models").fetchall() == [(first.model_id, 50)]
    assert db.execute("SELECT count(*) FROM lr_model.faces").fetchone()[0] == 50
    assert _staged_tables(db) == [f"faces_m{first.model_id}", f"points_m{first.model_id}"]
    assert _advisory_locks(db) == 0
    monkeypatch.setattr(meshes, "index_steps", steps)
    assert load_mesh(db, "lr", _grid(12), "idx", srid=SRID, replace=True).n_faces == 2 * 11 * 11


def test_no_reader_sees_the_model_before_it_is_published(dsn: str, db: psycopg.Connection, parallel: None) -> None:
    """At every progress report of a --replace load (rows copied, each index built), a reader sees
    the old model whole and nothing of the new one: no registry row, no row through the parents,
    and the filled tables themselves are not readable by collar_reader."""
    old = load_mesh(db, "lr", _grid(6), "seen", srid=SRID)
    seen: list[tuple] = []
    with psycopg.connect(_as_role(dsn, "collar_reader"), autocommit=True) as reader:
        def look(fraction: float) -> None:
            if fraction >= 1.0:
                return
            seen.append(reader.execute(
                """SELECT (SELECT string_agg(model_id::text, ',') FROM lr_model.models WHERE name = 'seen'),
                          (SELECT count(*) FROM lr_model.faces), (SELECT count(*) FROM lr_model.points),
                          (SELECT coalesce(bool_or(has_table_privilege(c.oid, 'SELECT')), false) FROM pg_class c
                            WHERE c.relnamespace = 'lr_model'::regnamespace AND c.relname ~ '_m[0-9]+$'
                              AND c.relname !~ %s)""", (f"_m{old.model_id}$",)).fetchone())

        new = load_mesh(db, "lr", _grid(20), "seen", srid=SRID, replace=True, progress=look)
    assert len(seen) >= 4
    assert set(seen) == {(str(old.model_id), 50, 36, False)}
    db.rollback()
    assert db.execute("SELECT model_id, n_faces FROM lr_model.models").fetchall() == [(new.model_id, 2 * 19 * 19)]


def test_tables_of_a_killed_load_are_dropped_by_the_next_load(dsn: str, db: psycopg.Connection) -> None:
    """Unattached points_mN / faces_mN with no registry row: dropped by the next load of the kind
    unless the load that reserved N still holds it (it is running)."""
    for table in ("faces_m900001", "points_m900002"):
        db.execute(sql.SQL("CREATE TABLE lr_model.{} (LIKE lr_model.{})").format(
            sql.Identifier(table), sql.Identifier(table.split("_")[0])))
    db.commit()
    with psycopg.connect(dsn, autocommit=True) as running:
        running.execute("SELECT pg_advisory_lock(%s, hashtext('lr:900002'))", (meshes.STAGE_LOCK_CLASS,))
        info = load_mesh(db, "lr", _grid(5), "after", srid=SRID)
        assert "faces_m900001" not in _staged_tables(db) and "points_m900002" in _staged_tables(db)
    load_mesh(db, "lr", _grid(5), "again", srid=SRID)
    left = _staged_tables(db)
    assert "points_m900002" not in left and f"faces_m{info.model_id}" in left
