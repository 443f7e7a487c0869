"""The Done-when of issue 9 on real PostGIS: one terrain, three scans integrated one after another,
every version exported as one PLY that passes the terrain-level quality checks
(collar.quality.check_terrain), locally and at georeferenced coordinates (x ~ 5 000 000 m).

Also: a revert while an apply run on the terrain is computing (CL053, nothing published), and
``model.check_versions`` finding a version written by the code before the ``_apply_run`` seam fix.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import psycopg
import pytest

from collar.db import runs
from collar.db.meshes import export_mesh, load_mesh
from collar.db.results import run_row
from collar.mesh import TriMesh
from collar.ply import read_ply, write_ply
from collar.quality import INVARIANTS, check_terrain, failed_invariants
from collar.worker import process_run
from collar_testing.cli import collar
from collar_testing.pipeline import apply_now
from collar_testing.town import GEO, SRID, load_object, terrain, terrain_object

ORDER = ("a", "b", "d")
TERRAIN_CHECKS = {"edges_manifold", "orientation_consistent", "seams_watertight", "zone_b_unchanged", "zone_a_unchanged",
                  "height_field_ccw", "height_field_no_overlap", "euler_characteristic"}


def by_name(checks: list[dict]) -> dict[str, dict]:
    return {c["name"]: c for c in checks}


@pytest.mark.parametrize("offset", [(0.0, 0.0), GEO], ids=["local", "georef"])
def test_three_scans_one_after_another_pass_the_terrain_checks(db: psycopg.Connection, dsn: str, tmp_path: Path,
                                                               offset: tuple[float, float]) -> None:
    base = terrain(offset)
    load_mesh(db, "lr", base, "dtm", srid=SRID)
    objects = {name: terrain_object(load_object(db, name, offset)) for name in ORDER}
    right_after = {1: export_mesh(db, "lr", "dtm")}
    for k, name in enumerate(ORDER, start=2):
        row = run_row(db, apply_now(db, dsn, name))
        assert row["status"] == "done", row["error"]
        assert row["lr_version"] == k - 1 and row["counts"]["applied_version"] == k
        right_after[k] = export_mesh(db, "lr", "dtm")
    assert int(right_after[4].vertices[:, 0].max()) > offset[0]  # kept its georeference
    for k in range(1, 5):
        # each version reproducible by export, by number, through a PLY file
        ply = tmp_path / f"dtm{k}.ply"
        write_ply(ply, export_mesh(db, "lr", f"dtm@{k}"))
        mesh = read_ply(ply)
        assert mesh.vertices.tobytes() == right_after[k].vertices.tobytes()
        assert np.array_equal(mesh.faces, right_after[k].faces)
        applied = [objects[n] for n in ORDER[: k - 1]]
        checks = check_terrain(mesh if k == 1 else _with_parts(mesh, right_after[k]), base, applied)
        assert {c["name"] for c in checks} == TERRAIN_CHECKS and TERRAIN_CHECKS <= set(INVARIANTS)
        assert failed_invariants(checks) == [], (k, failed_invariants(checks))
        assert all(c["status"] == "passed" for c in checks), [c for c in checks if c["status"] != "passed"]
        got = by_name(checks)
        assert got["zone_a_unchanged"]["faces"] == sum(int(o.object_face.sum()) for o in applied)
        assert got["zone_b_unchanged"]["far_faces"] > 100  # the far terrain is there and untouched
        assert got["euler_characteristic"]["value"] == 1 - (k - 1)
    # the stored versions agree: model.check_versions finds nothing wrong
    rows = db.execute("SELECT version, ok FROM model.check_versions('dtm') ORDER BY version").fetchall()
    assert rows == [(1, True), (2, True), (3, True), (4, True)]
    _broken_terrains_fail(right_after[4], base, [objects[n] for n in ORDER])


def _with_parts(read_back: TriMesh, exported: TriMesh) -> TriMesh:
    """The PLY read back, with the face ``part`` the export wrote (collar.ply reads only the known
    colour extras; the part column is checked equal here)."""
    if "part" in read_back.face_data:
        assert np.array_equal(read_back.face_data["part"], exported.face_data["part"])
        return read_back
    return TriMesh(read_back.vertices, read_back.faces, read_back.vertex_data, {"part": exported.face_data["part"]})


def _broken_terrains_fail(good: TriMesh, base: TriMesh, objects: list) -> None:
    """The checks can fail: a crack, a moved object vertex, a moved far vertex, a face laid twice."""
    part = good.face_data["part"]

    def failed(mesh: TriMesh) -> set[str]:
        return {c["name"] for c in failed_invariants(check_terrain(mesh, base, objects))}

    t = np.flatnonzero(part == 1)[0]
    keep = np.arange(good.n_faces) != t
    assert {"seams_watertight", "euler_characteristic"} <= failed(TriMesh(good.vertices, good.faces[keep], {},
                                                                       {"part": part[keep]}))
    only_object = np.setdiff1d(good.faces[part == 2].ravel(), good.faces[part != 2].ravel())
    moved = good.vertices.copy()
    moved[only_object[0], 2] = np.nextafter(moved[only_object[0], 2], np.inf)  # one ulp
    assert failed(TriMesh(moved, good.faces, {}, {"part": part})) == {"zone_a_unchanged"}
    far = good.faces[part == 0][np.argmax(np.hypot(*(good.vertices[good.faces[part == 0]].mean(axis=1)[:, :2]
                                                      - good.vertices[:, :2].min(axis=0)).T))]
    moved = good.vertices.copy()
    moved[far[0], 2] += 0.001
    assert failed(TriMesh(moved, good.faces, {}, {"part": part})) == {"zone_b_unchanged"}
    twice = np.vstack([good.faces, good.faces[t : t + 1]])
    assert {"edges_manifold", "height_field_no_overlap"} <= failed(TriMesh(good.vertices, twice, {},
                                                                           {"part": np.append(part, 1)}))


def test_revert_while_an_apply_run_computes_publishes_nothing(db: psycopg.Connection, dsn: str,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """CL053: the run was selected on version 2 (step 1, under the worker's claim); a revert made
    version 3 while steps 2-4 computed, before it published."""
    load_mesh(db, "lr", terrain(), "dtm", srid=SRID)
    for name in ("a", "b"):
        load_object(db, name)
    apply_now(db, dsn, "a")
    rb = runs.build_transition(db, "b", "dtm", apply=True)
    run = runs.claim(db, "test-worker", rb)
    assert run is not None
    db.commit()
    seen: dict[str, object] = {}
    fetch = runs.fetch_step_one

    def revert_after_step_one(conn: psycopg.Connection, r: runs.Run, **kw: object) -> runs.StepOneData:
        with psycopg.connect(dsn) as other:  # someone reverts while the run computes
            seen["selected_on"] = other.execute("SELECT lr_version FROM model.runs WHERE run_id = %s", (rb,)).fetchone()[0]
            seen["revert"] = other.execute("SELECT model.revert_model('dtm', version => 1)").fetchone()[0]
        seen["stored"] = _stored(db)
        seen["newest"] = export_mesh(db, "lr", "dtm")
        db.commit()
        return fetch(conn, r, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(runs, "fetch_step_one", revert_after_step_one)
    process_run(dsn, run, "test-worker")
    monkeypatch.undo()
    db.commit()
    assert (seen["selected_on"], seen["revert"]) == (2, 3)
    stored, newest_before = seen["stored"], seen["newest"]
    assert isinstance(newest_before, TriMesh)
    row = run_row(db, rb)
    assert row["status"] == "failed" and row["error_code"] == "CL053", row
    assert f"run {rb} was selected on version 2 of its terrain, which is now at version 3" in row["error"]
    assert "hint:" in row["error"] and "apply => true" in row["error"]
    assert "applied_version" not in (row["counts"] or {})
    # nothing changed: same versions, same stored faces and points, same newest terrain
    assert [v[:2] for v in db.execute("SELECT version, kind FROM model.versions('dtm')").fetchall()] == \
        [(1, "load"), (2, "apply"), (3, "revert")]
    assert _stored(db) == stored
    again = export_mesh(db, "lr", "dtm")
    assert again.vertices.tobytes() == newest_before.vertices.tobytes() and np.array_equal(again.faces, newest_before.faces)
    assert again.vertices.tobytes() == terrain().vertices.tobytes()
    # queued again, it starts from the newest version and publishes version 4
    row = run_row(db, apply_now(db, dsn, "b"))
    assert row["status"] == "done" and (row["lr_version"], row["counts"]["applied_version"]) == (3, 4)


def _stored(db: psycopg.Connection) -> tuple:
    return db.execute(
        "SELECT (SELECT count(*) FROM lr_model.faces f WHERE f.model_id = m.model_id), "
        "(SELECT count(*) FROM lr_model.faces f WHERE f.model_id = m.model_id AND f.died IS NULL), "
        "(SELECT count(*) FROM lr_model.points p WHERE p.model_id = m.model_id), m.n_faces, m.n_points "
        "FROM lr_model.models m WHERE m.name = 'dtm'").fetchone()


def test_check_versions_reports_a_version_from_before_the_seam_fix(db: psycopg.Connection, dsn: str) -> None:
    """Before 3d69294, _apply_run kept the LR vertex id of every transition vertex from the LR,
    zone C ones (blended heights) included: the version's faces pointed at points at the old LR
    heights while their corners and geom held the transition's. Such a version is made here by
    hand from a good one, and model.check_versions / collar versions --check report it."""
    load_mesh(db, "lr", terrain(), "dtm", srid=SRID)
    load_object(db, "a")
    ra = apply_now(db, dsn, "a")
    lr_id = db.execute("SELECT model_id FROM lr_model.models WHERE name = 'dtm'").fetchone()[0]
    # the old mapping: transition faces point at the LR vertex a zone C point came from
    n = db.execute("""
        WITH old AS (
          SELECT p.vertex_id AS new_vid, t.source_vertex_id AS lr_vid
            FROM model.transition_points t
            JOIN lr_model.points p ON p.model_id = %(m)s AND p.born = 2 AND p.x = t.x AND p.y = t.y AND p.z = t.z
           WHERE t.run_id = %(r)s AND t.origin = 1)
        UPDATE lr_model.faces f
           SET v1 = coalesce((SELECT lr_vid FROM old WHERE new_vid = f.v1), f.v1),
               v2 = coalesce((SELECT lr_vid FROM old WHERE new_vid = f.v2), f.v2),
               v3 = coalesce((SELECT lr_vid FROM old WHERE new_vid = f.v3), f.v3)
         WHERE f.model_id = %(m)s AND f.born = 2 AND f.part = 1
           AND (f.v1 IN (SELECT new_vid FROM old) OR f.v2 IN (SELECT new_vid FROM old) OR f.v3 IN (SELECT new_vid FROM old))
    """, {"m": lr_id, "r": ra}).rowcount
    db.commit()
    assert n > 0
    rows = db.execute("SELECT version, ok, corner_mismatch, worst_dz, open_edges, hint FROM model.check_versions('dtm') "
                      "ORDER BY version").fetchall()
    assert [(r[0], r[1]) for r in rows] == [(1, True), (2, False)]
    v2 = rows[1]
    assert v2[2] == n and 0.1 < v2[3] < 1.0 and v2[4] == 0  # watertight by ids, wrong by heights
    assert "collar revert dtm --to 1" in v2[5] and "--apply" in v2[5]
    # what the user saw then: the next scan, whose collar lies on a's transition, fails its run
    # (the collar's LR heights read from the corners, the surface from the points: 0.225 m off)
    load_object(db, "b")
    row = run_row(db, apply_now(db, dsn, "b"))
    assert row["status"] == "failed" and row["error"].startswith("invariant transition_on_lr failed: value 0.22")
    p = collar("versions", "dtm", "--check", dsn=dsn)
    assert p.returncode == 1, p.stderr
    assert "1 of the 2 versions of dtm are not valid TINs: 2" in p.stderr and "the newest version is one of them" in p.stderr
    lines = p.stdout.splitlines()
    assert lines[1].split()[:4] == ["1", "load", str(terrain().n_faces), "ok"]  # (no run: one column less)
    assert lines[2].split()[4] == "BAD" and lines[3].startswith("version 2: version 2 is not a valid TIN")
    # the repair the hint gives: revert to the last good version and apply the scans again
    db.execute("SELECT model.revert_model('dtm', version => 1)")
    db.commit()
    for name in ("a", "b"):
        assert run_row(db, apply_now(db, dsn, name))["status"] == "done"
    ok = dict(db.execute("SELECT version, ok FROM model.check_versions('dtm')").fetchall())
    assert ok == {1: True, 2: False, 3: True, 4: True, 5: True}
    p = collar("versions", "dtm", "--check", dsn=dsn)
    assert p.returncode == 1 and "the newest version is fine" in p.stderr
    # cracks by hand: a transition face taken out of version 5 leaves its 3 edges open; a load
    # face on the terrain's outer edge taken out of every version leaves its 2 inner edges open
    # (its outer edge lies on the terrain's own boundary, which is allowed to move)
    db.execute("UPDATE lr_model.faces SET died = 5 WHERE model_id = %s AND face_id = "
               "(SELECT min(face_id) FROM lr_model.faces WHERE model_id = %s AND born = 5 AND part = 1)", (lr_id, lr_id))
    db.execute("UPDATE lr_model.faces SET died = 1 WHERE model_id = %s AND face_id = 0", (lr_id,))  # the grid's corner
    db.commit()
    rows = {r[0]: r[1:] for r in db.execute("SELECT version, ok, corner_mismatch, open_edges, at FROM model.check_versions('dtm')")}
    assert rows[5][:3] == (False, 0, 3 + 2) and rows[5][3].startswith("POINT(")
    assert rows[1][:3] == rows[4][:3] == (False, 0, 2)
