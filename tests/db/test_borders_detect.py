"""Automatic borders in the database: the set 'auto', footprints and drawn layers as GIS users make them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import psycopg
import pytest

from collar.db.borders import detect_and_store, drawn_layer_geojson, load_borders_file, model_srid
from collar.db.meshes import load_mesh
from collar.db.runs import build_transition
from collar.errors import BorderError, InputError
from collar_testing import objects
from collar_testing.pipeline import run_case

SRID = 25832  # objects.OFFSET is a valid UTM position


def _load(db: psycopg.Connection, case: objects.ObjectCase, name: str = "case") -> None:
    load_mesh(db, "hr", case.hr, f"{name}_hr", srid=SRID, replace=True)
    load_mesh(db, "lr", case.lr, f"{name}_lr", srid=SRID, replace=True)


def _zone_a(db: psycopg.Connection, run_id: int) -> np.ndarray:
    return np.array([r[0] for r in db.execute(
        "SELECT face_id FROM model.run_hr_faces WHERE run_id = %s AND zone = 'A'", (run_id,)).fetchall()], np.int64)


def test_detected_set_auto_is_stored_with_its_thresholds_and_replaced(db: psycopg.Connection) -> None:
    case = objects.pits([(6, 6, 14, 14), (20, 18, 32, 30)])
    _load(db, case)
    det = detect_and_store(db, "case_hr", "case_lr")
    rows = db.execute("SELECT role, ordinal, source, params->>'dz_threshold', ST_SRID(geom) FROM hr_model.borders "
                      "WHERE border_set = 'auto' ORDER BY role, ordinal").fetchall()
    assert [(r[0], r[1], r[2]) for r in rows] == [("inner", 0, "auto"), ("inner", 1, "auto"), ("outer", 0, "auto")]
    assert float(rows[0][3]) == pytest.approx(det.thresholds["dz_threshold"]) and rows[0][4] == SRID
    params = db.execute("SELECT params FROM hr_model.borders WHERE role = 'outer'").fetchone()[0]
    assert params["lr_model"] == "case_lr" and len(params["detected_objects"]) == 2 and params["params"]["grow_edges"] == 1
    # rerun with other parameters: 'auto' is replaced, not added to
    detect_and_store(db, "case_hr", "case_lr", params=objects_params(grow_edges=2))
    n, grow = db.execute("SELECT count(*), max((params->'params'->>'grow_edges')::int) FROM hr_model.borders "
                         "WHERE border_set = 'auto'").fetchone()
    assert (n, grow) == (3, 2)
    # another set name is not overwritten silently
    detect_and_store(db, "case_hr", "case_lr", border_set="mine")
    with pytest.raises(InputError, match="already has a border set 'mine'"):
        detect_and_store(db, "case_hr", "case_lr", border_set="mine")


def objects_params(**kw):
    from collar.detect import DetectParams

    return DetectParams(**kw)


def test_sql_border_set_auto_is_detected_by_the_worker_at_claim(db: psycopg.Connection, dsn: str) -> None:
    case = objects.building()
    _load(db, case)
    db.commit()
    run_id, row, _, _ = run_case(db, dsn, border_set="auto", eps_strategy="curve")
    assert row["border_set"] == "auto"
    assert [c["name"] for c in row["report"]["checks"] if c["passed"] is False] == []
    zone_a = _zone_a(db, run_id)
    assert np.isin(np.flatnonzero(case.object_face), zone_a).all(), "an object face was blended"
    src = db.execute("SELECT DISTINCT source, params->>'lr_model' FROM hr_model.borders WHERE border_set = 'auto'").fetchall()
    assert src == [("auto", "case_lr")]


def test_sql_border_set_auto_uses_a_set_detected_ahead(db: psycopg.Connection, dsn: str) -> None:
    case = objects.pits([(10, 12, 22, 20)])
    _load(db, case)
    detect_and_store(db, "case_hr", "case_lr", params=objects_params(grow_edges=2))
    created = db.execute("SELECT max(created_at) FROM hr_model.borders WHERE border_set = 'auto'").fetchone()[0]
    db.commit()
    _, row, _, _ = run_case(db, dsn, border_set="auto")
    after = db.execute("SELECT max(created_at), max((params->'params'->>'grow_edges')::int) FROM hr_model.borders "
                       "WHERE border_set = 'auto'").fetchone()
    assert after == (created, 2), "the set detected (and perhaps edited) ahead is used as it is"


def test_sql_border_set_auto_with_no_object_fails_the_run_with_the_reason(db: psycopg.Connection, dsn: str) -> None:
    from collar.db.results import run_row
    from collar.db.runs import claim
    from collar.worker import process_run

    _load(db, objects.no_object())
    db.commit()
    run_id = build_transition(db, "case_hr", "case_lr", border_set="auto")
    run = claim(db, "test-worker", run_id)
    assert run is not None
    assert process_run(dsn, run, "test-worker") is False
    db.commit()
    row = run_row(db, run_id)
    assert row["status"] == "failed" and row["error"].startswith("no object found: no HR face differs from the terrain")
    assert db.execute("SELECT count(*) FROM hr_model.borders").fetchone()[0] == 0


def _footprint_table(db: psycopg.Connection, case: objects.ObjectCase, srid: int = 4326) -> None:
    """Footprints as a cadastre layer: MultiPolygon in WGS 84, primary key gid, geometry column the_geom;
    the first pit drawn 0.3 m too tight, the second as two parts of one row."""
    db.execute(f"CREATE TABLE public.cadastre (gid integer PRIMARY KEY, name text, the_geom geometry(MultiPolygon, {srid}))")
    for gid, ring, shrink in [(1, case.footprints[0], 0.3), (2, case.footprints[1], 0.0)]:
        wkt = "POLYGON ((" + ", ".join(f"{x!r} {y!r}" for x, y in np.vstack([ring, ring[:1]]).tolist()) + "))"
        db.execute(f"INSERT INTO public.cadastre VALUES (%s, %s, ST_Multi(ST_Transform(ST_Buffer(ST_GeomFromText(%s, {SRID}), "
                   f"-%s, 'join=mitre'), {srid})))", (gid, f"pit {gid}", wkt, shrink))
    db.commit()


def test_footprints_from_a_table_in_another_srid(db: psycopg.Connection) -> None:
    case = objects.pits([(6, 6, 14, 14), (20, 18, 32, 30)])
    _load(db, case)
    _footprint_table(db, case)
    det = detect_and_store(db, "case_hr", "case_lr", inner_from_table="public.cadastre")
    assert [o["label"] for o in det.objects] == ["footprint public.cadastre gid=1", "footprint public.cadastre gid=2"]
    assert not (case.object_face & ~det.object_face).any()
    det2 = detect_and_store(db, "case_hr", "case_lr", inner_from_table="public.cadastre", ids=["2"])
    assert len(det2.inner) == 1 and det2.thresholds["footprints"] == {"table": "public.cadastre", "ids": ["2"]}
    with pytest.raises(InputError, match=r"public.cadastre has no row with gid = 9"):
        detect_and_store(db, "case_hr", "case_lr", inner_from_table="public.cadastre", ids=["9"])
    # a footprint that falls off the patch is named by its key
    db.execute(f"INSERT INTO public.cadastre VALUES (3, 'elsewhere', ST_Transform(ST_GeomFromText("
               f"'MULTIPOLYGON(((0 0, 1 0, 1 1, 0 0)))', {SRID}), 4326))")
    db.commit()
    with pytest.raises(BorderError, match=r"footprint public.cadastre gid=3 covers no HR face"):
        detect_and_store(db, "case_hr", "case_lr", inner_from_table="public.cadastre", ids=["1", "3"])


def test_drawn_layer_any_geometry_column_srid_multipart_named_by_key(db: psycopg.Connection) -> None:
    case = objects.building()
    _load(db, case)
    db.execute("CREATE TABLE public.drawn (fid serial PRIMARY KEY, role text, shape geometry(MultiLineString, 4326))")
    ring = case.footprints[0]
    wkt = "MULTILINESTRING ((" + ", ".join(f"{x!r} {y!r}" for x, y in np.vstack([ring, ring[:1]]).tolist()) + "))"
    db.execute(f"INSERT INTO public.drawn (role, shape) VALUES ('inner', ST_Transform(ST_GeomFromText(%s, {SRID}), 4326))", (wkt,))
    db.commit()
    loops = load_borders_file(db, "case_hr", drawn_layer_geojson(db, "public.drawn", model_srid(db, "case_hr")))
    assert len(loops.inner) == 1 and len(loops.inner[0]) == 48  # the wall foot: 4 x 12 HR edges
    foot = case.hr.vertices[loops.inner[0]]
    assert np.allclose(foot[:, 2], objects.terrain(foot[:, 0], foot[:, 1]), atol=0.3)  # the ground, not the wall top
    # without the transform the 4326 degrees are 5 million metres off: named by the row's key
    db.execute("INSERT INTO public.drawn (role, shape) VALUES ('middle', ST_Transform(ST_GeomFromText(%s, %s), 4326))",
               (wkt, SRID))
    db.commit()
    with pytest.raises(BorderError, match=r"table public.drawn feature fid=2 has no valid 'role'"):
        load_borders_file(db, "case_hr", drawn_layer_geojson(db, "public.drawn", model_srid(db, "case_hr")))
    db.execute("CREATE TABLE public.nosrid (id int PRIMARY KEY, role text, geom geometry(LineString))")
    db.execute("INSERT INTO public.nosrid VALUES (1, 'inner', 'LINESTRING(0 0, 1 0, 1 1, 0 0)')")
    db.commit()
    with pytest.raises(InputError, match=r"public.nosrid is in SRID 0, the HR model in SRID 25832"):
        drawn_layer_geojson(db, "public.nosrid", SRID)


def _cli(*args: str, dsn: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("COLLAR_DSN", "PGHOST", "PGDATABASE", "PGSERVICE", "PGPORT")}
    return subprocess.run([sys.executable, "-m", "collar.cli", *args, "--dsn", dsn], capture_output=True, text=True,
                          timeout=120, env=env)


def test_cli_borders_detect(db: psycopg.Connection, dsn: str, tmp_path: Path) -> None:
    from collar.db.connect import connect

    connect(dsn).close()  # sql/ applied before the subprocesses, so their stderr holds only the command's lines
    _load(db, objects.pits([(10, 12, 22, 20)]))
    _load(db, objects.no_object(), name="bare")
    db.commit()
    ok = _cli("borders", "detect", "case_hr", "--lr", "case_lr", "--grow", "2", dsn=dsn)
    assert ok.returncode == 0, ok.stderr
    assert "stored border set 'auto' of 'case_hr': 1 inner border(s)" in ok.stdout and "Δz threshold 0.0" in ok.stdout
    grow = db.execute("SELECT DISTINCT params->'params'->>'grow_edges' FROM hr_model.borders WHERE border_set = 'auto'").fetchall()
    assert grow == [("2",)]
    bare = _cli("borders", "detect", "bare_hr", "--lr", "bare_lr", dsn=dsn)
    assert bare.returncode == 2 and bare.stderr.startswith("collar: error: no object found")
    assert "hint:" in bare.stderr and len(bare.stderr.strip().splitlines()) == 1
    usage = _cli("borders", "detect", "case_hr", "--lr", "case_lr", "--id", "3", dsn=dsn)
    assert usage.returncode == 2 and "--id selects rows of --inner-from-table" in usage.stderr
    no_borders = _cli("run", "--hr", "x.ply", "--lr", "y.ply", "--out", str(tmp_path), dsn=dsn)
    assert no_borders.returncode == 2 and "--borders auto" in no_borders.stderr
