"""Mesh problems that touch the collar are refused at build time (CL032); the same problems in
the far HR or inside the object are only reported, and the run goes through.

The load records where each problem is (hr_model.mesh_problems); ``model.build_transition``
refuses a duplicate vertex or a non-manifold edge in zone C before queueing anything. A face
against the majority in the collar is refused by step 1 (CL031: only its topological collar
tells an object's eave over the collar from a fold), and an unreferenced vertex is accepted
anywhere (sql/mesh_problems.sql says why).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import psycopg
import pytest

from collar.cli import main
from collar.db import runs
from collar.db.borders import load_borders_file
from collar.db.meshes import load_mesh
from collar.mesh import TriMesh, merge_duplicate_vertices
from collar.ply import write_ply
from collar.worker import run_worker
from collar_testing import synthetic
from collar_testing.broken import duplicate_at, far_fragment, fin_at, flipped_at, loose_at, vertex_at
from collar_testing.pipeline import rings_geojson

SRID = 25832
R_IN, R_OUT = 3.0, 6.0


@pytest.fixture(scope="module")
def case() -> synthetic.SyntheticCase:
    return synthetic.annulus_case(r_in=R_IN, r_out=R_OUT, h=0.5, lr_spacing=2.0)


def _link(mesh: TriMesh, x: float) -> np.ndarray:
    """The plan loop (counter-clockwise) of the neighbours of the vertex nearest (x, 0): a small
    inner border along HR edges."""
    k = vertex_at(mesh, x)
    nxt = {}
    for face in mesh.faces[(mesh.faces == k).any(axis=1)]:
        face = np.roll(face, -int(np.flatnonzero(face == k)[0]))
        nxt[int(face[1])] = int(face[2])
    loop = [next(iter(nxt))]
    while len(loop) < len(nxt):
        loop.append(nxt[loop[-1]])
    return mesh.vertices[loop, :2]


def _load(db: psycopg.Connection, case: synthetic.SyntheticCase, hr: TriMesh) -> None:
    load_mesh(db, "hr", hr, "hr", srid=SRID, replace=True)
    load_mesh(db, "lr", TriMesh(case.lr_xyz, case.lr_faces), "lr", srid=SRID, replace=True)
    load_borders_file(db, "hr", rings_geojson(case.outer_xy, case.inner_xy), replace=True)
    db.commit()


def _hr(case: synthetic.SyntheticCase) -> TriMesh:
    return TriMesh(case.hr_xyz, case.hr_faces)


@pytest.mark.parametrize(("broken", "kind", "words"), [
    (duplicate_at, "duplicate_vertex", "1 duplicate vertices"),
    (fin_at, "non_manifold_edge", "1 non-manifold edges"),
], ids=["duplicate", "non-manifold"])
def test_problem_in_the_collar_is_refused_before_queueing(db: psycopg.Connection, case: synthetic.SyntheticCase,
                                                          broken, kind: str, words: str) -> None:
    _load(db, case, broken(_hr(case), 4.5))
    rows = db.execute("SELECT kind, ST_AsText(geom) FROM hr_model.mesh_problems").fetchall()
    assert [r[0] for r in rows] == [kind]
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT model.build_transition(hr_model => 'hr', lr_model => 'lr')")
    d = info.value.diag
    assert d.sqlstate == "CL032"
    assert d.message_primary == f'HR model "hr" has mesh problems in the collar of border set "default": {words}'
    assert "First " + kind.replace("_", " ").replace("non manifold", "non-manifold") + " at POINT(" in d.message_detail
    assert "0 problem(s) outside the collar" in d.message_detail
    assert ("--merge-duplicates" if kind == "duplicate_vertex" else "Repair non Manifold Edges") in d.message_hint
    db.rollback()
    assert db.execute("SELECT count(*) FROM model.runs").fetchone()[0] == 0


def test_problems_outside_the_collar_leave_the_run_alone(db: psycopg.Connection, dsn: str,
                                                         case: synthetic.SyntheticCase) -> None:
    """A duplicate inside the object and a loose vertex in the collar: queued, and the run is done."""
    _load(db, case, loose_at(duplicate_at(_hr(case), 1.5), 4.5))
    kinds = dict(db.execute("SELECT kind, count(*) FROM hr_model.mesh_problems GROUP BY kind").fetchall())
    assert kinds == {"duplicate_vertex": 1, "unreferenced_vertex": 1}
    run_id = runs.build_transition(db, "hr", "lr")
    assert run_worker(dsn, once=True) == 1
    assert db.execute("SELECT status, error FROM model.runs WHERE run_id = %s", (run_id,)).fetchone() == ("done", None)


@pytest.mark.parametrize(("broken", "kind"), [
    (lambda m: fin_at(m, 1.0), "non_manifold_edge"),
    (lambda m: fin_at(far_fragment(m), 20.5, 0.5), "non_manifold_edge"),
    (lambda m: duplicate_at(far_fragment(m), 20.5, 0.5), "duplicate_vertex"),
], ids=["fin-in-object", "fin-in-far-hr", "duplicate-in-far-hr"])
def test_problems_outside_the_collar_are_accepted_at_build(db: psycopg.Connection, case: synthetic.SyntheticCase,
                                                           broken, kind: str) -> None:
    """Queued: only a problem in zone C is refused (the object may be 3D; the far HR is not used)."""
    _load(db, case, broken(_hr(case)))
    assert db.execute("SELECT kind FROM hr_model.mesh_problems").fetchall() == [(kind,)]
    run_id = runs.build_transition(db, "hr", "lr")
    assert db.execute("SELECT status FROM model.runs WHERE run_id = %s", (run_id,)).fetchone() == ("queued",)


def test_a_fold_in_the_collar_fails_the_run_at_step_one(db: psycopg.Connection, dsn: str,
                                                        case: synthetic.SyntheticCase) -> None:
    _load(db, case, flipped_at(_hr(case), 4.5))
    assert db.execute("SELECT kind FROM hr_model.mesh_problems").fetchall() == [("face_against_majority",)]
    run_id = runs.build_transition(db, "hr", "lr")
    run_worker(dsn, once=True)
    status, code, error = db.execute("SELECT status, error_code, error FROM model.runs WHERE run_id = %s",
                                     (run_id,)).fetchone()
    assert (status, code) == ("failed", "CL031")
    assert "1 collar faces are folded over or vertical" in error and "POINT(" in error
    assert db.execute("SELECT count(*) FROM model.run_results").fetchone()[0] == 0


def test_borders_moved_onto_a_problem_after_queueing_fail_the_run(db: psycopg.Connection, dsn: str,
                                                                  case: synthetic.SyntheticCase) -> None:
    """Step 1 checks again: a run queued with clean borders whose borders were then redrawn."""
    _load(db, case, duplicate_at(_hr(case), 2.0))  # inside the object for r_in = 3
    run_id = runs.build_transition(db, "hr", "lr")
    load_borders_file(db, "hr", rings_geojson(case.outer_xy, [_link(_hr(case), 0.5)]), replace=True)
    db.commit()
    run_worker(dsn, once=True)
    assert db.execute("SELECT status, error_code FROM model.runs WHERE run_id = %s", (run_id,)).fetchone() == (
        "failed", "CL032")


def test_cli_build_exits_2_and_merge_duplicates_repairs(db: psycopg.Connection, dsn: str, tmp_path: Path,
                                                        case: synthetic.SyntheticCase,
                                                        capsys: pytest.CaptureFixture[str],
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    broken = duplicate_at(_hr(case), 4.5)
    _load(db, case, broken)
    monkeypatch.setenv("COLLAR_DSN", dsn)
    monkeypatch.setenv("COLLAR_DATA_DIR", str(tmp_path / "no-cluster"))

    def cli(*argv: str) -> tuple[int, str]:
        capsys.readouterr()
        monkeypatch.setattr(sys, "argv", ["collar", *argv])
        try:
            main()
            code = 0
        except SystemExit as exc:
            code = int(exc.code or 0)
        return code, capsys.readouterr().err

    code, err = cli("build", "--hr", "hr", "--lr", "lr")
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("collar: error: HR model \"hr\" has mesh problems in the collar")
    assert db.execute("SELECT count(*) FROM model.runs").fetchone()[0] == 0
    path = tmp_path / "broken.ply"
    write_ply(path, broken)
    code, err = cli("load", "hr", str(path), "--name", "hr", "--srid", str(SRID), "--replace", "--merge-duplicates")
    assert code == 0, err
    db.rollback()
    assert db.execute("SELECT kind FROM hr_model.mesh_problems").fetchall() == [("unreferenced_vertex",)]
    load_borders_file(db, "hr", rings_geojson(case.outer_xy, case.inner_xy), replace=True)  # replace dropped them
    db.commit()
    code, err = cli("build", "--hr", "hr", "--lr", "lr")
    assert code == 0, err


def test_merge_keeps_vertex_ids_and_points_faces_at_the_first_copy() -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 4], [3, 2, 4]])
    merged, n = merge_duplicate_vertices(TriMesh(v, f))
    assert n == 1 and merged.n_vertices == 5
    assert merged.faces.tolist() == [[0, 1, 2], [0, 2, 4], [1, 2, 4]]


def test_scheduled_etl_skips_a_scan_with_problems_in_its_collar(db: psycopg.Connection,
                                                               case: synthetic.SyntheticCase) -> None:
    """model.queue_pending queues the clean scan; the broken one is named in a warning, not fatal."""
    _load(db, case, duplicate_at(_hr(case), 4.5))
    load_mesh(db, "hr", _hr(case), "clean", srid=SRID)
    load_borders_file(db, "clean", rings_geojson(case.outer_xy, case.inner_xy))
    db.commit()
    notices: list[str] = []
    db.add_notice_handler(lambda d: notices.append(d.message_primary or ""))
    queued = db.execute("SELECT hr_model FROM model.queue_pending(lr_model => 'lr')").fetchall()
    assert queued == [("clean",)]
    assert any('HR model "hr" not queued: HR model "hr" has mesh problems in the collar' in n for n in notices), notices
