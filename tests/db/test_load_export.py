"""Loading PLY meshes into hr_model / lr_model and exporting them back, on real PostGIS."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import psycopg
import pytest

from collar.db import meshes
from collar.db.meshes import export_mesh, load_mesh
from collar.errors import InputError, ModelExistsError, ModelNotFoundError
from collar.mesh import TriMesh
from collar.ply import read_ply, write_ply


def _grid(n: int = 20, x0: float = 500000.0, y0: float = 5820000.0) -> TriMesh:
    xs, ys = np.meshgrid(np.arange(n) * 0.731, np.arange(n) * 0.517)
    v = np.column_stack([x0 + xs.ravel(), y0 + ys.ravel(), 100 + np.sin(xs.ravel()) * 0.001])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    rgb = (np.arange(n * n) % 256).astype(np.uint8)
    return TriMesh(v, faces, {"red": rgb, "green": rgb[::-1].copy(), "blue": np.zeros(n * n, np.uint8)},
                   {"red": (np.arange(len(faces)) % 7).astype(np.uint8)})


def test_round_trip_is_exact_with_colours(db: psycopg.Connection) -> None:
    mesh = _grid()
    info = load_mesh(db, "lr", mesh, "grid", srid=25832)
    assert info.n_points == mesh.n_vertices and info.n_faces == mesh.n_faces
    back = export_mesh(db, "lr", "grid")
    assert (back.vertices == mesh.vertices).all()
    assert (back.faces == mesh.faces).all()
    for k in ("red", "green", "blue"):
        assert (back.vertex_data[k] == mesh.vertex_data[k]).all()
    assert (back.face_data["red"] == mesh.face_data["red"]).all()


def test_geometries_carry_the_srid_and_exact_coordinates(db: psycopg.Connection) -> None:
    mesh = _grid(5)
    load_mesh(db, "hr", mesh, "g", srid=25832)
    srids = db.execute("SELECT DISTINCT ST_SRID(geom) FROM hr_model.faces UNION SELECT DISTINCT ST_SRID(geom) FROM hr_model.points").fetchall()
    assert srids == [(25832,)]
    x, y, z, gx, gy, gz = db.execute(
        "SELECT x, y, z, ST_X(geom), ST_Y(geom), ST_Z(geom) FROM hr_model.points WHERE vertex_id = 7").fetchone()
    assert (x, y, z) == tuple(mesh.vertices[7]) == (gx, gy, gz)
    # the GiST index on faces can serve a footprint query (seqscan off: the table is tiny)
    db.execute("SET enable_seqscan = off")
    plan = "\n".join(r[0] for r in db.execute(
        "EXPLAIN SELECT face_id FROM hr_model.faces WHERE geom && ST_MakeEnvelope(500000, 5820000, 500001, 5820001, 25832)"))
    assert "Index" in plan


def test_srid_is_enforced_on_direct_inserts(db: psycopg.Connection) -> None:
    load_mesh(db, "hr", _grid(3), "g", srid=25832)
    mid = db.execute("SELECT model_id FROM hr_model.models WHERE name = 'g'").fetchone()[0]
    with pytest.raises(psycopg.errors.CheckViolation):
        db.execute("INSERT INTO hr_model.points (model_id, vertex_id, x, y, z, geom) VALUES (%s, 99, 0, 0, 0, ST_SetSRID(ST_MakePoint(0, 0, 0), 4326))", (mid,))


def test_duplicate_name_needs_replace(db: psycopg.Connection) -> None:
    load_mesh(db, "hr", _grid(4), "dup")
    with pytest.raises(ModelExistsError, match="already loaded"):
        load_mesh(db, "hr", _grid(5), "dup")
    info = load_mesh(db, "hr", _grid(5), "dup", replace=True)
    assert info.n_points == 25
    assert db.execute("SELECT count(*) FROM hr_model.points").fetchone()[0] == 25
    assert db.execute("SELECT count(*) FROM pg_tables WHERE schemaname = 'hr_model' AND tablename LIKE 'points_m%'").fetchone()[0] == 1


def test_unknown_srid_leaves_nothing(db: psycopg.Connection) -> None:
    with pytest.raises(InputError) as info:
        load_mesh(db, "hr", _grid(3), "bad", srid=990099)
    assert info.value.sqlstate == "CL001" and info.value.hint
    assert db.execute("SELECT count(*) FROM hr_model.models").fetchone()[0] == 0


def test_failure_during_face_copy_leaves_no_half_loaded_model(db: psycopg.Connection, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object, **kwargs: object) -> None:
        raise psycopg.errors.DataCorrupted("simulated failure after the points were copied")

    monkeypatch.setattr(meshes, "_copy_faces", broken)
    with pytest.raises(Exception):
        load_mesh(db, "lr", _grid(6), "half")
    db.rollback()
    assert db.execute("SELECT count(*) FROM lr_model.models").fetchone()[0] == 0
    assert db.execute("SELECT count(*) FROM lr_model.points").fetchone()[0] == 0
    assert db.execute("SELECT count(*) FROM pg_tables WHERE schemaname = 'lr_model' AND tablename LIKE '%_m%'").fetchone()[0] == 0


def test_failure_after_the_indexes_leaves_nothing_behind(db: psycopg.Connection, monkeypatch: pytest.MonkeyPatch) -> None:
    """A load failing at its last step (the layers, after COPY, keys, GiST indexes and attach)
    leaves no registry row, table or index of the model, and the name can be loaded again."""
    def broken(*args: object, **kwargs: object) -> None:
        raise psycopg.errors.DiskFull("simulated failure after the partitions were attached")

    monkeypatch.setattr(meshes, "create_model_layers", broken)
    with pytest.raises(Exception, match="simulated"):
        load_mesh(db, "lr", _grid(6), "late", srid=25832)
    db.rollback()
    assert db.execute("SELECT count(*) FROM lr_model.models").fetchone()[0] == 0
    assert db.execute("SELECT count(*) FROM pg_class c JOIN pg_namespace n ON n.oid = c.relnamespace "
                      "WHERE n.nspname = 'lr_model' AND c.relname ~ '_m[0-9]+'").fetchone()[0] == 0
    monkeypatch.undo()
    assert load_mesh(db, "lr", _grid(6), "late", srid=25832).n_faces == 50


def test_loaded_partitions_are_frozen_and_adopt_the_parents_indexes(db: psycopg.Connection) -> None:
    """The load's COPY writes its rows frozen and all-visible (COPY FREEZE into the partition new
    in its transaction: no hint-bit rewrite of the table by its first reader, no later
    anti-wraparound rewrite), and the changed-faces index made before the COPY is the partition's
    index of the parent's (the attach built no second one)."""
    info = load_mesh(db, "lr", _grid(40), "frozen", srid=25832)
    for table in (f"points_m{info.model_id}", f"faces_m{info.model_id}"):
        pages, visible = db.execute("SELECT relpages, relallvisible FROM pg_class WHERE oid = %s::regclass",
                                    (f"lr_model.{table}",)).fetchone()
        assert pages > 0 and visible == pages, (table, pages, visible)
    partial = db.execute(
        """SELECT p.relname FROM pg_index i JOIN pg_class c ON c.oid = i.indexrelid
             LEFT JOIN pg_inherits h ON h.inhrelid = c.oid LEFT JOIN pg_class p ON p.oid = h.inhparent
            WHERE i.indrelid = %s::regclass AND i.indpred IS NOT NULL""", (f"lr_model.faces_m{info.model_id}",)).fetchall()
    assert partial == [("lr_model_faces_changed_idx",)]


def test_export_unknown_model(db: psycopg.Connection) -> None:
    with pytest.raises(ModelNotFoundError, match="not found"):
        export_mesh(db, "hr", "ghost")


def test_drop_model_sql_function(db: psycopg.Connection) -> None:
    load_mesh(db, "lr", _grid(4), "gone")
    db.execute("SELECT model.drop_model('lr', 'gone')")
    assert db.execute("SELECT count(*) FROM lr_model.models").fetchone()[0] == 0
    with pytest.raises(psycopg.Error) as info:
        db.execute("SELECT model.drop_model('lr', 'gone')")
    assert info.value.diag.sqlstate == "CL010"


def test_real_scan_round_trips(db: psycopg.Connection, shared_data: Path, tmp_path: Path) -> None:
    mesh = read_ply(shared_data / "scan_face000.ply")
    load_mesh(db, "hr", mesh, "face000")
    back = export_mesh(db, "hr", "face000")
    out = tmp_path / "back.ply"
    write_ply(out, back)
    again = read_ply(out)
    assert (again.vertices == mesh.vertices).all() and (again.faces == mesh.faces).all()


# -- the CLI, as a user runs it ------------------------------------------------------------------
def _collar(*args: str, dsn: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "collar.cli", *args, "--dsn", dsn], capture_output=True, text=True)


def test_cli_load_and_export(dsn: str, tmp_path: Path) -> None:
    src = tmp_path / "in.ply"
    write_ply(src, _grid(8))
    res = _collar("load", "lr", str(src), "--name", "t", "--srid", "25832", dsn=dsn)
    assert res.returncode == 0, res.stderr
    assert "64 vertices" in res.stdout
    out = tmp_path / "out.ply"
    res = _collar("export", "lr", "t", "-o", str(out), dsn=dsn)
    assert res.returncode == 0, res.stderr
    assert (read_ply(out).vertices == _grid(8).vertices).all()


def test_cli_errors_are_one_line_and_non_zero(dsn: str, tmp_path: Path) -> None:
    res = _collar("load", "hr", str(tmp_path / "missing.ply"), "--name", "x", dsn=dsn)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "no such file" in res.stderr
    src = tmp_path / "in.ply"
    write_ply(src, _grid(3))
    assert _collar("load", "hr", str(src), "--name", "x", dsn=dsn).returncode == 0
    res = _collar("load", "hr", str(src), "--name", "x", dsn=dsn)
    assert res.returncode == 3 and "--replace" in res.stderr and res.stderr.strip().count("\n") == 0
    res = _collar("load", "hr", str(src), "--name", "y", "--srid", "990099", dsn=dsn)
    assert res.returncode == 2 and "unknown SRID" in res.stderr


def test_borders_drawn_in_a_postgis_table(db: psycopg.Connection) -> None:
    """QGIS users draw borders into a table (role, geom); collar snaps them like GeoJSON ones."""
    from collar.db.borders import drawn_layer_geojson, load_borders_file
    from collar_testing import synthetic

    case = synthetic.annulus_case()
    load_mesh(db, "hr", TriMesh(case.hr_xyz, case.hr_faces), "drawn", srid=0)
    db.execute("CREATE TABLE public.my_borders (role text, geom geometry(LineString))")
    for role, ring in [("inner", case.inner_xy[0]), ("outer", case.outer_xy)]:
        closed = np.vstack([ring, ring[:1]])
        wkt = "LINESTRING (" + ", ".join(f"{x!r} {y!r}" for x, y in closed.tolist()) + ")"
        db.execute("INSERT INTO public.my_borders VALUES (%s, ST_GeomFromText(%s))", (role, wkt))
    db.commit()
    loops = load_borders_file(db, "drawn", drawn_layer_geojson(db, "public.my_borders"))
    assert len(loops.inner) == 1 and len(loops.outer) == len(case.outer_xy)
    rows = db.execute("SELECT role, cardinality(vertex_ids) FROM hr_model.borders ORDER BY role").fetchall()
    assert rows == [("inner", len(case.inner_xy[0])), ("outer", len(case.outer_xy))]
    with pytest.raises(InputError, match="no_such_table does not exist"):
        drawn_layer_geojson(db, "public.no_such_table")


def test_cli_load_logs_its_progress_in_a_non_terminal(tmp_path: Path, dsn: str, db: psycopg.Connection,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """``collar load`` reports the fraction loaded (rows copied, indexes built) as the run's steps
    do: fraction lines in a log, rising to 100 %, a bar on a terminal."""
    import re

    from click.testing import CliRunner

    import collar.oneshot as oneshot
    from collar.cli import cli

    monkeypatch.setattr(oneshot, "PLAIN_EVERY_S", 0.0)  # every advance prints (the load takes < 2 s)
    write_ply(tmp_path / "t.ply", _grid(30))
    res = CliRunner().invoke(cli, ["load", "lr", str(tmp_path / "t.ply"), "--name", "prog", "--srid", "25832", "--dsn", dsn])
    assert res.exit_code == 0, res.output
    fracs = [float(m) for m in re.findall(r"load LR (\d+)%", res.output)]
    assert len(fracs) >= 4 and fracs[-1] == 100.0, res.output
    assert fracs == sorted(fracs), res.output
    assert db.execute("SELECT n_faces FROM lr_model.models WHERE name = 'prog'").fetchone()[0] == 2 * 29 * 29
