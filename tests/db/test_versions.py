"""Terrain versions on real PostGIS: apply runs one after another, export each version, revert,
refuse a collar on an earlier object, and serialise two workers on one terrain.

Two annulus objects 10 m apart on one LR grid: each collar (r 3..6) covers part of the other's
transition surface (which is terrain once applied) but neither touches the other's object.
"""

from __future__ import annotations

import threading

import numpy as np
import psycopg
import pytest

from collar.db import runs
from collar.db.meshes import export_mesh, load_mesh
from collar.db.results import run_row
from collar.mesh import TriMesh
from collar.worker import process_run, run_worker
from collar_testing import synthetic
from collar_testing.pipeline import apply_now
from collar_testing.town import (
    CENTRES,
    SRID,
    assert_valid_tin,
    boundary_edges,
    hr_object,
    load_object,
    terrain,
    tri_set,
)


def versions(db: psycopg.Connection) -> list[tuple]:
    db.commit()
    return db.execute("SELECT version, kind, run_id, hr_model, faces_added, faces_removed, n_faces, newest "
                      "FROM model.versions('dtm')").fetchall()


@pytest.mark.parametrize("order", [("a", "b"), ("b", "a")])
def test_two_objects_applied_in_either_order(town: psycopg.Connection, dsn: str, order: tuple[str, str]) -> None:
    db = town
    lr0 = terrain()
    v1 = export_mesh(db, "lr", "dtm")
    assert np.array_equal(v1.vertices, lr0.vertices) and np.array_equal(v1.faces, lr0.faces)
    cases = {n: hr_object(CENTRES[n]) for n in order}
    exports = {1: v1}
    run_ids = []
    for k, name in enumerate(order, start=2):
        r = apply_now(db, dsn, name)
        row = run_row(db, r)
        assert row["status"] == "done", row["error"]
        assert row["lr_version"] == k - 1 and row["counts"]["applied_version"] == k
        run_ids.append(r)
        exports[k] = export_mesh(db, "lr", "dtm")
        assert_valid_tin(exports[k], boundary_edges(lr0))
        assert set(np.unique(exports[k].face_data["part"])) == {0, 1, 2}
    # the second collar lies partly on the first one's transition surface (terrain by then)
    second = run_row(db, run_ids[1])
    reused = db.execute("SELECT count(*) FROM model.run_lr_faces s JOIN lr_model.faces f ON f.face_id = s.face_id "
                        "AND f.model_id = (SELECT model_id FROM lr_model.models WHERE name = 'dtm') "
                        "WHERE s.run_id = %s AND f.part = 1", (second["run_id"],)).fetchone()[0]
    assert reused > 0
    newest = exports[3]
    tris = tri_set(newest)
    # both objects bit for bit
    for name, case in cases.items():
        obj = TriMesh(case.hr_xyz, case.hr_faces[~np.isin(np.arange(len(case.hr_faces)), _collar_face_index(case))])
        assert tri_set(obj) <= tris, f"object {name} changed"
    # far terrain untouched: LR faces more than 9 m from both centres
    cen = lr0.vertices[lr0.faces].mean(axis=1)
    far = np.ones(len(lr0.faces), bool)
    for c in (CENTRES["a"], CENTRES["b"]):
        far &= np.hypot(cen[:, 0] - c[0], cen[:, 1] - c[1]) > 9.0
    assert far.sum() > 100
    assert tri_set(TriMesh(lr0.vertices, lr0.faces[far])) <= tris
    # each version reproducible by export, by number
    for k, mesh in exports.items():
        again = export_mesh(db, "lr", f"dtm@{k}")
        assert np.array_equal(again.vertices, mesh.vertices) and np.array_equal(again.faces, mesh.faces)
    # a version costs what it changed: the faces table holds the load plus the added faces only
    vs = versions(db)
    assert [v[:4] for v in vs] == [(1, "load", None, None), (2, "apply", run_ids[0], order[0]),
                                   (3, "apply", run_ids[1], order[1])]
    stored = db.execute("SELECT count(*) FROM lr_model.faces f JOIN lr_model.models m USING (model_id) "
                        "WHERE m.name = 'dtm'").fetchone()[0]
    assert stored == lr0.n_faces + sum(v[4] for v in vs[1:])
    # and replaced only faces near its own collar (centroids within r_out + one LR cell diagonal)
    for v, name in zip(vs[1:], order):
        cx, cy = CENTRES[name]
        far_killed = db.execute(
            "SELECT count(*) FROM lr_model.faces f JOIN lr_model.models m USING (model_id) WHERE m.name = 'dtm' "
            "AND f.died = %s AND ST_Distance(ST_Centroid(f.geom), ST_SetSRID(ST_MakePoint(%s, %s), %s)) > 6 + 2.9",
            (v[0], cx, cy, SRID)).fetchone()[0]
        assert v[5] > 0 and far_killed == 0
    assert [v[6] for v in vs] == [exports[k].n_faces for k in (1, 2, 3)]
    assert [v[7] for v in vs] == [False, False, True]


def _collar_face_index(case: synthetic.SyntheticCase) -> np.ndarray:
    """Indices into case.hr_faces of the collar faces (the rest is the object)."""
    collar = case.hr_collar[case.hr_collar_faces]
    key = {tuple(sorted(f)) for f in collar.tolist()}
    return np.array([i for i, f in enumerate(case.hr_faces.tolist()) if tuple(sorted(f)) in key], dtype=np.int64)


def test_revert_makes_an_old_version_the_newest(town: psycopg.Connection, dsn: str) -> None:
    db = town
    apply_now(db, dsn, "a")
    v2 = export_mesh(db, "lr", "dtm")
    apply_now(db, dsn, "b")
    assert db.execute("SELECT model.revert_model('dtm', version => 2)").fetchone()[0] == 4
    db.commit()
    v4 = export_mesh(db, "lr", "dtm")
    assert tri_set(v4) == tri_set(v2) and v4.n_faces == v2.n_faces
    assert_valid_tin(v4, boundary_edges(terrain()))
    kinds = [(v[0], v[1]) for v in versions(db)]
    assert kinds == [(1, "load"), (2, "apply"), (3, "apply"), (4, "revert")]
    # back to the load; b applies again on top of it
    db.execute("SELECT model.revert_model('dtm', version => 1)")
    db.commit()
    assert tri_set(export_mesh(db, "lr", "dtm")) == tri_set(terrain())
    r = apply_now(db, dsn, "b")
    assert run_row(db, r)["status"] == "done"
    # reverting to the newest or a missing version is refused
    for bad in (6, 0, 99):
        with pytest.raises(psycopg.Error) as info:
            db.execute("SELECT model.revert_model('dtm', version => %s)", (bad,))
        db.rollback()
        assert info.value.diag.sqlstate == "CL051" and info.value.diag.message_hint


def test_collar_on_an_earlier_object_is_refused_naming_it(town: psycopg.Connection, dsn: str) -> None:
    db = town
    ra = apply_now(db, dsn, "a")
    load_object(db, "c")  # centred 3.5 m from a: its collar lies on a's object
    rc = apply_now(db, dsn, "c")
    row = run_row(db, rc)
    assert row["status"] == "failed" and row["error_code"] == "CL052"
    assert f'overlaps object "a" applied by run {ra} (terrain version 2)' in row["error"], row["error"]
    assert "around POINT(" in row["error"] and "hint:" in row["error"]
    # nothing was published
    assert [v[0] for v in versions(db)] == [1, 2]


def test_apply_to_an_old_version_and_unknown_versions_are_refused(town: psycopg.Connection, dsn: str) -> None:
    db = town
    apply_now(db, dsn, "a")
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT model.build_transition('b', 'dtm@1', apply => true)")
    db.rollback()
    assert info.value.diag.sqlstate == "CL050"
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT model.build_transition('b', 'dtm@7')")
    db.rollback()
    assert info.value.diag.sqlstate == "CL051" and "versions are 1 to 2" in info.value.diag.message_detail
    # a plain run may read an old version: its result is built on the load, not on a's result
    r = runs.build_transition(db, "b", "dtm@1")
    run = runs.claim(db, "w", r)
    assert run is not None
    process_run(dsn, run, "w")
    db.commit()
    row = run_row(db, r)
    assert row["status"] == "done" and row["lr_version"] == 1
    assert [v[0] for v in versions(db)] == [1, 2]  # not an apply: no version


def test_two_workers_apply_runs_on_one_terrain_one_at_a_time(town: psycopg.Connection, dsn: str) -> None:
    db = town
    ra = runs.build_transition(db, "a", "dtm", apply=True)
    rb = runs.build_transition(db, "b", "dtm", apply=True)
    worked: list[int] = []
    threads = [threading.Thread(target=lambda: worked.append(run_worker(dsn, once=True))) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    db.commit()
    a, b = run_row(db, ra), run_row(db, rb)
    assert (a["status"], b["status"]) == ("done", "done"), (a["error"], b["error"])
    # the second started from the first one's result
    assert (a["lr_version"], b["lr_version"]) == (1, 2)
    assert b["started_at"] >= a["finished_at"]
    assert [(v[0], v[2]) for v in versions(db)] == [(1, None), (2, ra), (3, rb)]
    assert_valid_tin(export_mesh(db, "lr", "dtm"), boundary_edges(terrain()))


def test_load_replace_never_creates_a_version(town: psycopg.Connection, dsn: str) -> None:
    db = town
    load_mesh(db, "lr", terrain(), "dtm", srid=SRID, replace=True)
    assert [v[:2] for v in versions(db)] == [(1, "load")]


def test_an_applied_version_is_its_transition_surface(town: psycopg.Connection, dsn: str) -> None:
    """The faces of a version point at points with the heights their corner columns hold: the
    zone C LR vertices of the transition (blended heights) are new points, only the seam with
    zone B reuses LR vertices. Reusing every LR vertex id once left version 2's faces at the old LR
    heights by the points and at the transition's by the columns (0.51 m apart), and the next
    run's collar on it failed transition_on_lr by 0.225 m."""
    db = town
    r = apply_now(db, dsn, "a")
    assert run_row(db, r)["status"] == "done"
    lr_id = db.execute("SELECT model_id FROM lr_model.models WHERE name = 'dtm'").fetchone()[0]
    n, worst = db.execute(
        "SELECT count(*), max(greatest(abs(f.ax - a.x), abs(f.ay - a.y), abs(f.az - a.z), abs(f.bx - b.x), "
        "abs(f.by - b.y), abs(f.bz - b.z), abs(f.cx - c.x), abs(f.cy - c.y), abs(f.cz - c.z))) "
        "FROM lr_model.faces f "
        "JOIN lr_model.points a ON a.model_id = f.model_id AND a.vertex_id = f.v1 "
        "JOIN lr_model.points b ON b.model_id = f.model_id AND b.vertex_id = f.v2 "
        "JOIN lr_model.points c ON c.model_id = f.model_id AND c.vertex_id = f.v3 "
        "WHERE f.model_id = %s AND model._alive(f.born, f.died, 2)", (lr_id,)).fetchone()
    assert n == db.execute("SELECT n_faces FROM model.versions('dtm') WHERE version = 2").fetchone()[0]
    assert worst == 0.0
    # the exported version holds the run's transition surface, triangle for triangle
    trans = db.execute("SELECT t.x, t.y, t.z FROM model.transition_points t WHERE t.run_id = %s ORDER BY t.vertex_id",
                       (r,)).fetchall()
    tf = np.array(db.execute("SELECT v1, v2, v3 FROM model.transition_faces WHERE run_id = %s", (r,)).fetchall())
    assert tri_set(TriMesh(np.array(trans, dtype=np.float64), tf)) <= tri_set(export_mesh(db, "lr", "dtm"))


def test_apply_run_publishes_a_finished_run_or_marks_a_queued_one(town: psycopg.Connection, dsn: str) -> None:
    db = town
    # a finished plain run, applied afterwards
    ra = runs.build_transition(db, "a", "dtm")
    run = runs.claim(db, "w", ra)
    assert run is not None
    process_run(dsn, run, "w")
    db.commit()
    assert [v[0] for v in versions(db)] == [1]
    assert db.execute("SELECT model.apply_run(%s)", (ra,)).fetchone()[0] == 2
    db.commit()
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT model.apply_run(%s)", (ra,))
    db.rollback()
    assert info.value.diag.sqlstate == "CL050" and "already applied as version 2" in info.value.diag.message_primary
    # a queued plain run, marked: it publishes when it succeeds, on top of version 2
    rb = runs.build_transition(db, "b", "dtm")
    assert db.execute("SELECT model.apply_run(%s)", (rb,)).fetchone()[0] is None
    db.commit()
    assert run_worker(dsn, once=True) == 1
    row = run_row(db, rb)
    assert row["status"] == "done" and row["lr_version"] == 2 and row["counts"]["applied_version"] == 3
    assert [(v[0], v[2]) for v in versions(db)] == [(1, None), (2, ra), (3, rb)]
