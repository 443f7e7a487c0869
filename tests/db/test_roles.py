"""Least-privilege roles: collar_reader, collar_writer and collar_worker each do their job through
collar's own code paths, and anything beyond it is refused with 42501.

Sessions take a role with libpq's ``options=-c role=...`` (how a deployment without one login
per role can run ``collar worker``); privileges are then checked against that role alone.
"""

from __future__ import annotations

from urllib.parse import quote

import numpy as np
import psycopg
import pytest

from collar.db import runs
from collar.db.borders import load_borders_file
from collar.db.connect import connect
from collar.db.meshes import load_mesh
from collar.mesh import TriMesh
from collar.worker import run_worker
from collar_testing import synthetic
from collar_testing.pipeline import rings_geojson

SRID = 25832


def as_role(dsn: str, role: str) -> str:
    return f"{dsn}&options={quote(f'-c role={role}')}"


def _case():
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    return (TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
            rings_geojson(case.outer_xy, case.inner_xy))


@pytest.fixture
def worked(dsn: str) -> dict[str, int]:
    """Writer loads, draws borders and queues two runs, cancels one; the worker works the other."""
    hr, lr, borders = _case()
    writer = connect(as_role(dsn, "collar_writer"))  # the migration check on connect passes too
    assert writer.execute("SELECT current_user").fetchone()[0] == "collar_writer"
    load_mesh(writer, "hr", hr, "case_hr", srid=SRID)
    load_mesh(writer, "lr", lr, "case_lr", srid=SRID)
    load_borders_file(writer, "case_hr", borders)
    keep = runs.build_transition(writer, "case_hr", "case_lr")
    drop = runs.build_transition(writer, "case_hr", "case_lr")
    writer.execute("SELECT model.cancel_run(%s)", (drop,))
    writer.commit()
    assert run_worker(as_role(dsn, "collar_worker"), once=True) == 1
    model_id = writer.execute("SELECT model_id FROM hr_model.models WHERE name = 'case_hr'").fetchone()[0]
    writer.close()
    return {"run": keep, "cancelled": drop, "hr_model": model_id}


def test_each_role_does_its_job(dsn: str, worked: dict[str, int]) -> None:
    rid, mid = worked["run"], worked["hr_model"]
    with psycopg.connect(as_role(dsn, "collar_reader")) as reader:
        status = dict(reader.execute("SELECT run_id, status FROM model.runs").fetchall())
        assert status == {rid: "done", worked["cancelled"]: "cancelled"}
        for relation in ("hr_model.models", "lr_model.points", "hr_model.borders", "model.transition_faces",
                         "model.transition_points", f"model.run_{rid}_integrated", f"model.transition_faces_r{rid}",
                         f"hr_model.points_m{mid}", "model.run_results"):
            n = reader.execute(f"SELECT count(*) FROM {relation}").fetchone()[0]
            assert n > 0, relation
        parts = dict(reader.execute(f"SELECT part, count(*) FROM model.run_{rid}_integrated GROUP BY part").fetchall())
        assert set(parts) == {"lr", "transition", "hr"}
    # the writer deletes history only when asked, with its own grants
    with psycopg.connect(as_role(dsn, "collar_writer")) as writer:
        writer.execute("SELECT model.delete_run(%s)", (worked["cancelled"],))
        writer.execute("SELECT model.drop_model('lr', 'case_lr', cascade => true)")
        writer.commit()
        assert writer.execute("SELECT count(*) FROM model.runs").fetchone()[0] == 0
        assert writer.execute("SELECT to_regclass(%s)", (f"model.transition_faces_r{rid}",)).fetchone()[0] is None


BEYOND_THEIR_JOB = [
    ("collar_reader", "INSERT INTO hr_model.models (name, srid) VALUES ('x', 0)"),
    ("collar_reader", "UPDATE model.runs SET status = 'queued'"),
    ("collar_reader", "SELECT model.cancel_run({run})"),
    ("collar_reader", "SELECT model.build_transition(hr_model => 'case_hr', lr_model => 'case_lr')"),
    ("collar_reader", "SELECT model.drop_model('hr', 'case_hr', cascade => true)"),
    ("collar_reader", "DELETE FROM hr_model.borders"),
    ("collar_reader", "CREATE TABLE model.mine (a int)"),
    ("collar_reader", "COPY (SELECT 1) TO PROGRAM 'id'"),
    ("collar_writer", "UPDATE model.runs SET status = 'running', worker = 'me'"),  # claiming is the worker's
    ("collar_writer", "INSERT INTO model.run_results (run_id, worker) VALUES ({run}, 'me')"),
    ("collar_writer", "SELECT model.create_run_layers({run})"),
    ("collar_writer", "CREATE TABLE model.transition_faces_r999 (LIKE model.transition_faces)"),
    ("collar_writer", "DELETE FROM model.runs"),
    ("collar_writer", "DROP TABLE model.transition_faces_r{run}"),
    ("collar_writer", "CREATE ROLE sneaky SUPERUSER"),
    ("collar_worker", "INSERT INTO hr_model.models (name, srid) VALUES ('x', 0)"),
    ("collar_worker", "CREATE TABLE hr_model.points_m999 (LIKE hr_model.points)"),
    ("collar_worker", "INSERT INTO hr_model.borders (model_id, role, vertex_ids, geom) "
                      "VALUES ({hr_model}, 'inner', '{{1,2,3}}', 'LINESTRING Z (0 0 0, 1 1 1)')"),
    ("collar_worker", "SELECT model.cancel_run({run})"),
    ("collar_worker", "SELECT model.drop_model('hr', 'case_hr', cascade => true)"),
    ("collar_worker", "SELECT model.build_transition(hr_model => 'case_hr', lr_model => 'case_lr')"),
    ("collar_worker", "DELETE FROM model.runs"),
    ("collar_worker", "DROP TABLE hr_model.points_m{hr_model}"),
]


def test_each_role_can_do_nothing_more(dsn: str, worked: dict[str, int]) -> None:
    """One set-up for all the refusals (a worked run costs seconds); each in its own session."""
    wrong = []
    for role, query in BEYOND_THEIR_JOB:
        with psycopg.connect(as_role(dsn, role)) as conn:
            try:
                conn.execute(query.format(**worked))
                wrong.append((role, query, "accepted"))
            except psycopg.Error as exc:
                if exc.diag.sqlstate != "42501":
                    wrong.append((role, query, exc.diag.sqlstate, exc.diag.message_primary))
    assert wrong == []


def test_attach_partition_accepts_only_collars_own_partitions(dsn: str, worked: dict[str, int]) -> None:
    with psycopg.connect(as_role(dsn, "collar_worker"), autocommit=True) as w:
        w.execute("CREATE TABLE model.stray (LIKE model.transition_faces)")
        with pytest.raises(psycopg.Error) as info:
            w.execute("SELECT model.attach_partition('model.transition_faces', 'model.stray', %s)", (worked["run"],))
        assert info.value.diag.sqlstate == "42501"
        w.execute("CREATE TABLE model.transition_faces_r424242 (LIKE model.transition_faces)")
        with pytest.raises(psycopg.Error) as info:  # no run 424242
            w.execute("SELECT model.attach_partition('model.transition_faces', 'model.transition_faces_r424242', 424242)")
        assert info.value.diag.sqlstate == "42501"
        w.execute("DROP TABLE model.stray, model.transition_faces_r424242")


def test_security_definer_functions_pin_their_search_path(db: psycopg.Connection) -> None:
    rows = db.execute("""SELECT p.proname, p.proconfig FROM pg_proc p
                          WHERE p.pronamespace = 'model'::regnamespace AND p.prosecdef ORDER BY 1""").fetchall()
    names = {r[0] for r in rows}
    assert {"attach_partition", "build_transition", "cancel_run", "delete_run", "drop_model", "create_run_layers", "create_model_layers"} <= names
    for name, config in rows:
        assert config and any(c.startswith("search_path=pg_catalog") for c in config), (name, config)
    public = db.execute("""SELECT p.proname FROM pg_proc p WHERE p.pronamespace = 'model'::regnamespace AND p.prosecdef
                              AND has_function_privilege('public', p.oid, 'EXECUTE')""").fetchall()
    assert public == []


def test_worker_role_completes_an_apply_run_that_the_writer_queued(dsn: str) -> None:
    """collar_writer loads a terrain and an object and queues an apply run; `collar worker` as
    collar_worker publishes version 2; collar_reader reads the new version's layers, not more."""
    from collar.db.meshes import export_mesh
    from collar_testing.cli import collar
    from collar_testing.town import load_object, terrain

    with connect(as_role(dsn, "collar_writer")) as writer:
        load_mesh(writer, "lr", terrain(), "dtm", srid=SRID)
        load_object(writer, "a")
        run_id = runs.build_transition(writer, "a", "dtm", apply=True)
    done = collar("worker", "--once", dsn=as_role(dsn, "collar_worker"))  # the command, as deployed
    assert done.returncode == 0, done.stderr
    with psycopg.connect(as_role(dsn, "collar_reader")) as reader:
        status, error, applied = reader.execute(
            "SELECT status, error, counts->>'applied_version' FROM model.runs WHERE run_id = %s", (run_id,)).fetchone()
        assert (status, error, applied) == ("done", None, "2")
        assert reader.execute("SELECT version, kind, run_id FROM model.versions('dtm')").fetchall() == [
            (1, "load", None), (2, "apply", run_id)]
        parts = dict(reader.execute("SELECT part, count(*) FROM lr_model.dtm_faces GROUP BY part").fetchall())
        assert set(parts) == {0, 1, 2}  # the layer QGIS opens shows the new version
        assert reader.execute("SELECT count(*) FROM lr_model.dtm_points").fetchone()[0] > terrain().n_vertices
        assert reader.execute("SELECT count(*) FROM model.lr_faces('dtm@2') WHERE run_id = %s",
                              (run_id,)).fetchone()[0] == sum(n for p, n in parts.items() if p)
        assert set(np.unique(export_mesh(reader, "lr", "dtm").face_data["part"])) == {0, 1, 2}
        reader.rollback()
        refused = []
        for query in ("UPDATE lr_model.faces SET died = NULL WHERE died = 2",
                      "INSERT INTO lr_model.versions (model_id, version, kind, n_faces) SELECT model_id, 3, 'apply', 0 "
                      "FROM lr_model.models",
                      "DELETE FROM lr_model.points WHERE born = 2",
                      f"SELECT model.apply_run({run_id})",
                      "SELECT model.revert_model('dtm', 1)"):
            try:
                reader.execute(query)
                refused.append((query, "accepted"))
            except psycopg.Error as exc:
                if exc.diag.sqlstate != "42501":
                    refused.append((query, exc.diag.sqlstate))
            reader.rollback()
        assert refused == []
