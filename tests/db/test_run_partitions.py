"""The HR step-1 selections as per-run partitions (migrations/0021, issue 7).

Queueing a run makes and attaches its empty ``model.run_hr_faces_r<id>`` /
``model.run_hr_points_r<id>``; step 1 truncates and fills them in its transaction; readers keep
querying the parents. Checked here: the partitions are attached and readable through the
parents, a requeued step 1 replaces their rows, a failed one leaves them empty, deleting a run
drops them, two step 1s in parallel both land, and a database with runs stored before the
migration keeps their rows.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator

import psycopg
import pytest

from collar.db.migrate import migrate
from collar_testing.pipeline import load_annulus

PARTS = ("run_hr_faces", "run_hr_points")


def partitions(db: psycopg.Connection, run_id: int) -> dict[str, str | None]:
    """For each HR selection of the run: the parent its partition is attached to (None: detached)."""
    out: dict[str, str | None] = {}
    for t in PARTS:
        row = db.execute(
            """SELECT (SELECT i.inhparent::regclass::text FROM pg_inherits i WHERE i.inhrelid = c.oid)
                 FROM pg_class c WHERE c.oid = to_regclass(%s)""", (f"model.{t}_r{run_id}",)).fetchone()
        if row is not None:
            out[t] = row[0]
    return out


def test_step_one_attaches_its_partitions_and_delete_drops_them(db: psycopg.Connection) -> None:
    load_annulus(db)
    run_id = db.execute("SELECT model.build_transition('case_hr', 'case_lr')").fetchone()[0]
    db.commit()
    # queueing made them, empty and attached (step 1 attaches nothing: see test_faults)
    assert partitions(db, run_id) == {"run_hr_faces": "model.run_hr_faces", "run_hr_points": "model.run_hr_points"}
    assert db.execute(f"SELECT count(*) FROM model.run_hr_faces_r{run_id}").fetchone() == (0,)
    counts = db.execute("SELECT model.run_step_one(%s)", (run_id,)).fetchone()[0]
    db.commit()
    assert partitions(db, run_id) == {"run_hr_faces": "model.run_hr_faces", "run_hr_points": "model.run_hr_points"}
    n_c = db.execute("SELECT count(*) FROM model.run_hr_faces WHERE run_id = %s AND zone = 'C'", (run_id,)).fetchone()[0]
    n_v = db.execute("SELECT count(*) FROM model.run_hr_points WHERE run_id = %s", (run_id,)).fetchone()[0]
    assert (n_c, n_v) == (counts["hr_collar_faces"], counts["hr_collar_vertices"])
    # the points keep their key (the worker reads them in vertex order); a reader role sees them
    key = db.execute("""SELECT pg_get_constraintdef(oid) FROM pg_constraint
                         WHERE conrelid = %s::regclass AND contype = 'p'""", (f"model.run_hr_points_r{run_id}",)).fetchone()
    assert key == ("PRIMARY KEY (run_id, vertex_id)",)
    assert db.execute("SELECT has_table_privilege('collar_reader', %s, 'SELECT')",
                      (f"model.run_hr_faces_r{run_id}",)).fetchone()[0]
    # a requeued run's step 1 replaces them
    again = db.execute("SELECT model.run_step_one(%s)", (run_id,)).fetchone()[0]
    db.commit()
    assert again == counts
    assert db.execute("SELECT count(*) FROM model.run_hr_faces WHERE run_id = %s", (run_id,)).fetchone()[0] == \
        counts["hr_collar_faces"] + counts["hr_object_faces"]
    db.execute("SELECT model.delete_run(%s)", (run_id,))
    db.commit()
    assert partitions(db, run_id) == {}


def test_a_failed_step_one_leaves_no_rows(db: psycopg.Connection) -> None:
    load_annulus(db)
    run_id = db.execute("SELECT model.build_transition('case_hr', 'case_lr')").fetchone()[0]
    db.commit()
    # an LR terrain that no longer covers the collar: step 1 fails with CL030 after classifying
    db.execute("""UPDATE lr_model.faces SET died = 1 WHERE model_id = (SELECT model_id FROM lr_model.models WHERE name = 'case_lr')""")
    with pytest.raises(psycopg.Error) as err:
        db.execute("SELECT model.run_step_one(%s)", (run_id,))
    db.rollback()
    assert err.value.sqlstate is not None and err.value.sqlstate.startswith("CL")
    assert db.execute("SELECT count(*) FROM model.run_hr_faces WHERE run_id = %s", (run_id,)).fetchone() == (0,)


def test_two_step_ones_in_parallel_both_attach(db: psycopg.Connection, dsn: str) -> None:
    """Two step 1s at once, each holding its transaction open a while: neither waits for the other."""
    load_annulus(db)
    ids = [db.execute("SELECT model.build_transition('case_hr', 'case_lr')").fetchone()[0] for _ in range(2)]
    db.commit()
    errors: list[BaseException] = []
    start = threading.Barrier(2)

    def step_one(run_id: int) -> None:
        try:
            with psycopg.connect(dsn) as conn:
                start.wait()
                conn.execute("SELECT model.run_step_one(%s)", (run_id,))
                conn.execute("SELECT pg_sleep(0.3)")  # hold the attach lock a while before commit
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=step_one, args=(r,)) for r in ids]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert errors == []
    rows = db.execute("SELECT run_id, count(*) FROM model.run_hr_faces WHERE run_id = ANY(%s) GROUP BY 1 ORDER BY 1",
                      (ids,)).fetchall()
    assert [r for r, _ in rows] == ids and rows[0][1] == rows[1][1] > 0


@pytest.fixture
def scratch_db(maintenance_dsn: str) -> Iterator[Callable[[], str]]:
    name = "mig_run_partitions"
    with psycopg.connect(maintenance_dsn, autocommit=True) as admin:
        admin.execute(f"DROP DATABASE IF EXISTS {name}")
        admin.execute(f"CREATE DATABASE {name}")
    yield lambda: maintenance_dsn.replace("/postgres?", f"/{name}?")
    with psycopg.connect(maintenance_dsn, autocommit=True) as admin:
        admin.execute(f"DROP DATABASE IF EXISTS {name}")


def test_upgrade_moves_stored_selections_into_partitions(scratch_db: Callable[[], str]) -> None:
    """A database whose runs were selected before 0021 keeps every row, now in per-run partitions."""
    with psycopg.connect(scratch_db()) as conn:
        migrate(conn, upto=20)
        conn.commit()
        for run_id, n in ((7, 5), (9, 3)):
            conn.execute("INSERT INTO model.run_hr_faces SELECT %s, i, CASE WHEN i < 2 THEN 'A' ELSE 'C' END "
                         "FROM generate_series(0, %s - 1) i", (run_id, n))
            conn.execute("INSERT INTO model.run_hr_points SELECT %s, i, i * 0.5 FROM generate_series(0, %s - 1) i", (run_id, n))
        before = {t: conn.execute(f"SELECT * FROM model.{t} ORDER BY 1, 2").fetchall() for t in PARTS}
        # a run layer view over the old table (a done run's model.run_<id>_integrated reads it)
        conn.execute("CREATE VIEW model.run_7_integrated AS SELECT face_id FROM model.run_hr_faces WHERE run_id = 7")
        conn.commit()
        assert migrate(conn)[0] == 21
        conn.commit()
        for t in PARTS:
            assert conn.execute(f"SELECT * FROM model.{t} ORDER BY 1, 2").fetchall() == before[t]
            assert conn.execute("SELECT relkind FROM pg_class WHERE oid = %s::regclass", (f"model.{t}",)).fetchone() == ("p",)
        assert partitions(conn, 7) == {"run_hr_faces": "model.run_hr_faces", "run_hr_points": "model.run_hr_points"}
        assert conn.execute("SELECT count(*) FROM model.run_hr_faces_r9").fetchone() == (3,)
        # dropped with the old table; refresh_layers re-makes the layers of runs that are done
        assert conn.execute("SELECT to_regclass('model.run_7_integrated')").fetchone() == (None,)
        assert conn.execute("SELECT obj_description('model.run_hr_points_r9'::regclass, 'pg_class')").fetchone()[0]
        # rows go only into a run's partition (made when the run is queued)
        with pytest.raises(psycopg.errors.CheckViolation):
            conn.execute("INSERT INTO model.run_hr_faces VALUES (11, 0, 'C')")
        conn.rollback()


def test_step_one_in_a_session_that_used_temp_tables(db: psycopg.Connection) -> None:
    """temp_buffers cannot change once a session touched a temp table: step 1 then keeps the size it has."""
    load_annulus(db)
    db.execute("CREATE TEMP TABLE scratch (a int)")
    db.execute("INSERT INTO scratch VALUES (1)")
    before = db.execute("SHOW temp_buffers").fetchone()
    run_id = db.execute("SELECT model.build_transition('case_hr', 'case_lr')").fetchone()[0]
    counts = db.execute("SELECT model.run_step_one(%s)", (run_id,)).fetchone()[0]
    assert counts["hr_collar_faces"] > 0
    assert db.execute("SHOW temp_buffers").fetchone() == before
