"""Three scans into one terrain, as users do it: with the CLI (run --apply, build + apply,
versions, export dtm@N, revert) and with the Python API on an SQLAlchemy engine."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import psycopg
import pytest
import sqlalchemy as sa
from geoalchemy2.shape import to_shape
from plyfile import PlyData

from collar import api
from collar.errors import InputError
from collar.mesh import TriMesh
from collar.ply import read_ply, write_ply
from collar.worker import run_worker
from collar_testing.cli import collar
from collar_testing.pipeline import rings_geojson
from collar_testing.town import CENTRES, SRID, assert_valid_tin, boundary_edges, hr_object, terrain, tri_set


def write_scan(tmp: Path, name: str, centre: tuple[float, float]) -> tuple[Path, Path]:
    case = hr_object(centre)
    ply, geo = tmp / f"{name}.ply", tmp / f"{name}.geojson"
    write_ply(ply, TriMesh(case.hr_xyz, case.hr_faces))
    geo.write_text(json.dumps(rings_geojson(case.outer_xy, case.inner_xy)))
    return ply, geo


def test_three_scans_with_the_cli(tmp_path: Path, dsn: str) -> None:
    write_ply(tmp_path / "dtm.ply", terrain())
    scans = {n: write_scan(tmp_path, n, c) for n, c in (("a", CENTRES["a"]), ("b", CENTRES["b"]), ("d", (19.0, 4.0)))}
    assert collar("load", "lr", tmp_path / "dtm.ply", "--name", "dtm", "--srid", SRID, dsn=dsn).returncode == 0
    # one shot onto the loaded terrain (the HR scan takes the terrain's SRID)
    p = collar("run", "--hr", scans["a"][0], "--lr-model", "dtm", "--borders", scans["a"][1], "--out", tmp_path / "a",
               "--apply", dsn=dsn)
    assert p.returncode == 0, p.stderr
    assert "applied to dtm as version 2" in p.stdout
    # queue, work, then apply the finished run
    for name in ("b", "d"):
        ply, geo = scans[name]
        assert collar("load", "hr", ply, "--name", name, "--srid", SRID, dsn=dsn).returncode == 0
        assert collar("borders", "load", name, geo, dsn=dsn).returncode == 0
    p = collar("build", "--hr", "b", "--lr", "dtm", dsn=dsn)
    assert p.returncode == 0, p.stderr
    rb = int(p.stdout.strip())
    p = collar("build", "--hr", "d", "--lr", "dtm", "--apply", dsn=dsn)
    rd = int(p.stdout.strip())
    assert collar("worker", "--once", dsn=dsn).returncode == 0
    p = collar("apply", str(rb), dsn=dsn)
    # d (apply) was done first, as version 3; b was selected on version 2 and is refused
    assert p.returncode == 2 and "was selected on version 2 of its terrain, which is now at version 3" in p.stderr, p.stderr
    p = collar("build", "--hr", "b", "--lr", "dtm", "--apply", dsn=dsn)
    assert collar("worker", "--once", dsn=dsn).returncode == 0
    p = collar("versions", "dtm", dsn=dsn)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 5 and lines[1].split()[:2] == ["1", "load"] and lines[4].split()[0] == "4*"
    assert [ln.split()[3] for ln in lines[2:]] == ["a", "d", "b"]
    assert str(rd) in lines[3]
    # the newest version as one valid indexed TIN; version 1 is the load, bit for bit
    assert collar("export", "lr", "dtm", "-o", tmp_path / "dtm4.ply", dsn=dsn).returncode == 0
    assert collar("export", "lr", "dtm@1", "-o", tmp_path / "dtm1.ply", dsn=dsn).returncode == 0
    newest, first = read_ply(tmp_path / "dtm4.ply"), read_ply(tmp_path / "dtm1.ply")
    assert_valid_tin(newest, boundary_edges(terrain()))
    assert np.array_equal(first.vertices, terrain().vertices) and np.array_equal(first.faces, terrain().faces)
    part = PlyData.read(str(tmp_path / "dtm4.ply"))["face"]["part"]
    assert set(np.unique(part)) == {0, 1, 2}
    p = collar("revert", "dtm", "--to", "2", dsn=dsn)
    assert p.returncode == 0 and "version 5 has the content of version 2" in p.stdout, p.stderr
    assert collar("export", "lr", "dtm@2", "-o", tmp_path / "dtm2.ply", dsn=dsn).returncode == 0
    assert collar("export", "lr", "dtm", "-o", tmp_path / "dtm5.ply", dsn=dsn).returncode == 0
    assert tri_set(read_ply(tmp_path / "dtm5.ply")) == tri_set(read_ply(tmp_path / "dtm2.ply"))
    p = collar("export", "lr", "dtm@9", "-o", tmp_path / "x.ply", dsn=dsn)
    assert p.returncode == 2 and 'LR model "dtm" has no version 9' in p.stderr and "hint:" in p.stderr


def test_python_api_on_an_sqlalchemy_engine(tmp_path: Path, dsn: str) -> None:
    engine = sa.create_engine(dsn.replace("postgresql://", "postgresql+psycopg://"))
    write_ply(tmp_path / "dtm.ply", terrain())
    api.load_model(engine, "lr", tmp_path / "dtm.ply", "dtm", srid=SRID)
    ply, geo = write_scan(tmp_path, "a", CENTRES["a"])
    api.load_model(engine, "hr", ply, "a", srid=SRID)
    api.load_borders(engine, "a", geo)
    run_id = api.build(engine, "a", "dtm", apply=True)
    with pytest.raises(Exception, match="did not finish within"):
        api.wait(engine, run_id, timeout=0.5)  # no worker yet
    worker = threading.Thread(target=run_worker, args=(dsn,), kwargs={"once": True})
    worker.start()
    row = api.wait(engine, run_id, timeout=120)
    worker.join()
    assert row["status"] == "done" and row["counts"]["applied_version"] == 2
    assert [v["version"] for v in api.versions(engine, "dtm")] == [1, 2]
    with engine.connect() as conn:
        # results as tables with geometry columns
        faces = conn.execute(sa.select(api.transition_faces.c.face_id, api.transition_faces.c.geom)
                             .where(api.transition_faces.c.run_id == run_id)).all()
        assert len(faces) == row["counts"]["transition_faces"]
        tri = to_shape(faces[0].geom)
        assert tri.geom_type == "Polygon" and tri.has_z and len(tri.exterior.coords) == 4
        t = api.lr_faces
        newest = conn.execute(sa.select(sa.func.count()).select_from(t).where(t.c.died.is_(None), t.c.part == 2)).scalar()
        assert newest == row["counts"]["hr_object_faces"]
        view = api.integrated_view(run_id)
        parts = dict(conn.execute(sa.select(view.c.part, sa.func.count()).group_by(view.c.part)).all())
        assert set(parts) == {"lr", "transition", "hr"}
        # a psycopg connection works too, and errors are collar's
        raw = conn.connection.driver_connection
        assert isinstance(raw, psycopg.Connection)
    assert api.revert(engine, "dtm", 1) == 3
    with pytest.raises(InputError, match="cannot revert LR model \"dtm\" to version 7"):
        api.revert(engine, "dtm", 7)
    engine.dispose()


def test_one_shot_apply_keeps_an_applied_scan_of_the_same_file_name(tmp_path: Path, dsn: str) -> None:
    """Scans of a survey often share a file name (east/hr.ply, west/hr.ply): collar run names the
    HR model after the file and replaces it, which would delete the run that made a version. It
    refuses (exit 2, hint --hr-name) and leaves everything as it was; a version keeps its object's
    name when the HR model is replaced later on purpose."""
    write_ply(tmp_path / "dtm.ply", terrain())
    assert collar("load", "lr", tmp_path / "dtm.ply", "--name", "dtm", "--srid", SRID, dsn=dsn).returncode == 0
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        ply, geo = write_scan(tmp_path / name, "hr", CENTRES[name])
    p = collar("run", "--hr", tmp_path / "a/hr.ply", "--lr-model", "dtm", "--borders", tmp_path / "a/hr.geojson",
               "--out", tmp_path / "out_a", "--apply", dsn=dsn)
    assert p.returncode == 0 and "applied to dtm as version 2" in p.stdout, p.stderr
    p = collar("run", "--hr", tmp_path / "b/hr.ply", "--lr-model", "dtm", "--borders", tmp_path / "b/hr.geojson",
               "--out", tmp_path / "out_b", "--apply", dsn=dsn)
    assert p.returncode == 2, p.stderr
    assert "HR model 'hr' is in terrain dtm as version 2 (run 1)" in p.stderr and "--hr-name" in p.stderr
    with psycopg.connect(dsn) as conn:
        assert conn.execute("SELECT count(*) FROM model.runs WHERE run_id = 1").fetchone()[0] == 1
        assert conn.execute("SELECT count(*) FROM hr_model.models").fetchone()[0] == 1
    p = collar("run", "--hr", tmp_path / "b/hr.ply", "--hr-name", "b", "--lr-model", "dtm",
               "--borders", tmp_path / "b/hr.geojson", "--out", tmp_path / "out_b", "--apply", dsn=dsn)
    assert p.returncode == 0 and "applied to dtm as version 3" in p.stdout, p.stderr
    # replaced on purpose, with its runs: the terrain's history still names the object
    assert collar("load", "hr", tmp_path / "a/hr.ply", "--name", "hr", "--srid", SRID, "--replace", "--cascade",
                  dsn=dsn).returncode == 0
    lines = collar("versions", "dtm", dsn=dsn).stdout.strip().splitlines()
    assert [ln.split()[3] for ln in lines[2:]] == ["hr", "b"]
