"""The ``collar`` command line as a user runs it: a subprocess against the test database."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import psycopg
import pytest
from plyfile import PlyData

from collar.mesh import ORIGIN_CROSSING, ORIGIN_HR, ORIGIN_LR, TriMesh
from collar.samples import bundled_sample_dir
from collar_testing import synthetic
from collar_testing.cli import collar
from collar_testing.pipeline import load_case, rings_geojson

SAMPLE = bundled_sample_dir()
SAMPLE_SRID = 26915


@pytest.fixture(autouse=True)
def _schema_up_to_date(dsn: str) -> None:
    """Apply pending sql/*.sql changes in-process first (the template database may predate an edit
    of sql/), so the commands' stderr holds only what the test is about, not migration log lines."""
    from collar.db.connect import connect

    connect(dsn).close()


def sample_run(tmp: Path, dsn: str, *extra: str) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp / "out"
    p = collar("run", "--hr", SAMPLE / "hr.ply", "--lr", SAMPLE / "lr.ply", "--borders", SAMPLE / "borders.geojson",
               "--out", out, "--srid", str(SAMPLE_SRID), *extra, dsn=dsn)
    assert p.returncode == 0, p.stderr
    return p, out


def props(ply: PlyData, element: str) -> dict[str, str]:
    """Property name -> PLY type name as written in the header (list properties: 'list COUNT ITEM')."""
    out: dict[str, str] = {}
    current = None
    for line in str(ply.header).splitlines():
        words = line.split()
        if words[:1] == ["element"]:
            current = words[1]
        elif words[:1] == ["property"] and current == element:
            out[words[-1]] = " ".join(words[1:-1])
    return out


def check_names(report: dict) -> dict[str, bool | None]:
    return {c["name"]: c.get("passed") for c in report["checks"]}


def test_run_on_the_bundled_sample_writes_ply_and_report(tmp_path: Path, dsn: str, db: psycopg.Connection) -> None:
    p, out = sample_run(tmp_path, dsn)
    assert "transition faces" in p.stdout
    # transition.ply: the vertex attributes of docs/design.md §4, doubles, origin as uchar
    tr = PlyData.read(str(out / "transition.ply"))
    vprops = props(tr, "vertex")
    for name in ("x", "y", "z", "z_low", "z_high", "dz", "d_n", "lambda"):
        assert vprops.get(name) in ("double", "float64"), (name, vprops)
    assert vprops["origin"] in ("uchar", "uint8")
    assert "eps" not in vprops  # no simplification: no tolerance to report
    assert list(props(tr, "face")) == ["vertex_indices"]
    faces = np.vstack(tr["face"]["vertex_indices"])
    assert faces.shape[1] == 3 and faces.max() < tr["vertex"].count
    x = np.asarray(tr["vertex"]["x"])
    assert x.min() > 429000 and x.max() < 430000  # georeferenced coordinates kept
    origin = np.asarray(tr["vertex"]["origin"])
    assert set(np.unique(origin)) <= {ORIGIN_HR, ORIGIN_LR, ORIGIN_CROSSING} and (origin == ORIGIN_HR).any() and (origin == ORIGIN_LR).any()
    d_n = np.asarray(tr["vertex"]["d_n"])
    assert d_n.min() >= 0 and d_n.max() <= 1
    # integrated.ply: per-face part and the paper's colours
    integ = PlyData.read(str(out / "integrated.ply"))
    fprops = props(integ, "face")
    for name in ("part", "red", "green", "blue"):
        assert fprops.get(name) in ("uchar", "uint8"), (name, fprops)
    assert fprops["vertex_indices"].startswith("list")
    assert set(np.unique(np.asarray(integ["face"]["part"]))) == {0, 1, 2}
    # report.json: every check passed except the density one (no simplification was asked for)
    report = json.loads((out / "report.json").read_text())
    checks = check_names(report)
    failed = {k for k, v in checks.items() if v is False}
    assert failed == set(), failed
    # no simplification was asked for: density and the eps bound do not apply
    assert {k for k, v in checks.items() if v is None} == {"density_grows_outward", "eps_bound"}, checks
    assert report["invariants_passed"] and report["warnings"] == [] and report["all_checks_passed"]
    assert report["counts"]["transition_faces"] == len(faces)
    assert report["inputs"]["srid"] == SAMPLE_SRID
    assert report["epsilon"]["strategy"] == "none"
    # the run is in the database too, done, with the sample's SRID
    status, srid = db.execute("SELECT status, srid FROM model.runs ORDER BY run_id DESC LIMIT 1").fetchone()
    assert (status, srid) == ("done", SAMPLE_SRID)


def test_run_with_sigma_h_simplifies(tmp_path: Path, dsn: str) -> None:
    _, simp = sample_run(tmp_path, dsn, "--sigma-h", "0.15")
    report = json.loads((simp / "report.json").read_text())
    # the unsimplified surface is what `collar run` without --sigma-h writes
    n_plain = report["counts"]["transition_faces_unsimplified"]
    tr = PlyData.read(str(simp / "transition.ply"))
    assert tr["face"].count == report["counts"]["transition_faces"]
    assert tr["face"].count < 0.5 * n_plain, (tr["face"].count, n_plain)
    vprops = props(tr, "vertex")
    assert vprops.get("eps") in ("double", "float64"), vprops
    eps = np.asarray(tr["vertex"]["eps"])
    assert np.nanmax(eps) == pytest.approx(0.15)
    assert np.nanmin(eps) == pytest.approx(0.0)  # 0 at the inner border
    checks = check_names(report)
    assert checks["density_grows_outward"] is True
    assert [k for k, v in checks.items() if v is False] == []
    assert report["epsilon"]["strategy"] == "sigma-h" and report["epsilon"]["value"] == pytest.approx(0.15)


def test_run_against_a_loaded_lr_model(tmp_path: Path, dsn: str, db: psycopg.Connection) -> None:
    """--lr-model: the terrain is loaded once; the run reads and loads only the HR mesh, takes the
    model's SRID, and writes the same integrated model as a run given the LR file."""
    load = collar("load", "lr", SAMPLE / "lr.ply", "--name", "terrain_once", "--srid", str(SAMPLE_SRID), "--replace", dsn=dsn)
    assert load.returncode == 0, load.stderr
    (n_lr_before,) = db.execute("SELECT count(*) FROM lr_model.models").fetchone()
    out = tmp_path / "out"
    p = collar("run", "--hr", SAMPLE / "hr.ply", "--lr-model", "terrain_once", "--borders", SAMPLE / "borders.geojson",
               "--out", out, dsn=dsn)
    assert p.returncode == 0, p.stderr
    (n_lr_after,) = db.execute("SELECT count(*) FROM lr_model.models").fetchone()
    assert n_lr_after == n_lr_before  # no LR loaded by the run
    report = json.loads((out / "report.json").read_text())
    assert report["inputs"]["lr"] == "model terrain_once"
    assert report["inputs"]["srid"] == SAMPLE_SRID  # taken from the loaded model
    assert "read_ply_s" in report["command_timings"]
    # the same integrated model as from the LR file (read from the database instead of the file's arrays)
    _, by_file = sample_run(tmp_path / "file", dsn)
    a, b = PlyData.read(str(out / "integrated.ply")), PlyData.read(str(by_file / "integrated.ply"))
    assert a["face"].count == b["face"].count and a["vertex"].count == b["vertex"].count
    for axis in ("x", "y", "z"):
        assert np.array_equal(np.asarray(a["vertex"][axis]), np.asarray(b["vertex"][axis]))
    assert np.array_equal(np.vstack(a["face"]["vertex_indices"]), np.vstack(b["face"]["vertex_indices"]))


def test_run_needs_exactly_one_lr_source(tmp_path: Path, dsn: str) -> None:
    base = ("run", "--hr", SAMPLE / "hr.ply", "--borders", SAMPLE / "borders.geojson", "--out", tmp_path / "out")
    neither = collar(*base, dsn=dsn)
    both = collar(*base, "--lr", SAMPLE / "lr.ply", "--lr-model", "x", dsn=dsn)
    for p in (neither, both):
        assert p.returncode == 2 and "--lr-model" in p.stderr, p.stderr
    missing = collar(*base, "--lr-model", "no_such_terrain", dsn=dsn)
    line = _one_error_line(missing)
    assert "no_such_terrain" in line and "collar load lr" in line
    assert not (tmp_path / "out" / "report.json").exists()


_PROGRESS_LINE = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+ INFO collar\.oneshot: .* \d+%$")


def _one_error_line(p: subprocess.CompletedProcess) -> str:
    """The error is one line; progress lines logged before it (a slow load on a busy machine
    prints its fractions) are no part of it, anything else is."""
    assert p.returncode != 0
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not _PROGRESS_LINE.match(ln)]
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    return lines[0]


def test_run_with_a_missing_file_fails_with_one_line(tmp_path: Path, dsn: str) -> None:
    p = collar("run", "--hr", tmp_path / "nope.ply", "--lr", SAMPLE / "lr.ply", "--borders", SAMPLE / "borders.geojson",
               "--out", tmp_path / "out", "--srid", str(SAMPLE_SRID), dsn=dsn)
    line = _one_error_line(p)
    assert "nope.ply" in line
    assert not (tmp_path / "out" / "report.json").exists()


def test_run_with_bad_borders_fails_with_one_line(tmp_path: Path, dsn: str) -> None:
    bad = tmp_path / "borders.geojson"
    # an inner border far away from the HR patch: it cannot snap to HR edges
    ring = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0], [0.0, 0.0]]
    bad.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "inner"}, "geometry": {"type": "LineString", "coordinates": ring}},
        {"type": "Feature", "properties": {"role": "outer", "outer": "auto"}, "geometry": None}]}))
    p = collar("run", "--hr", SAMPLE / "hr.ply", "--lr", SAMPLE / "lr.ply", "--borders", bad,
               "--out", tmp_path / "out", "--srid", str(SAMPLE_SRID), dsn=dsn)
    line = _one_error_line(p)
    assert line.startswith("collar: error:")
    assert p.returncode == 2  # bad input


def test_run_with_unparsable_borders_fails_with_one_line(tmp_path: Path, dsn: str) -> None:
    bad = tmp_path / "borders.geojson"
    bad.write_text("{ not json")
    p = collar("run", "--hr", SAMPLE / "hr.ply", "--lr", SAMPLE / "lr.ply", "--borders", bad,
               "--out", tmp_path / "out", dsn=dsn)
    line = _one_error_line(p)
    assert "JSON" in line and p.returncode == 2


def test_build_worker_status_round_trip(db: psycopg.Connection, dsn: str) -> None:
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    load_case(db, TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
              rings_geojson(case.outer_xy, case.inner_xy), srid=25832)
    p = collar("build", "--hr", "case_hr", "--lr", "case_lr", "--weight", "linear", dsn=dsn)
    assert p.returncode == 0, p.stderr
    run_id = int(p.stdout.strip())
    p = collar("status", str(run_id), dsn=dsn)
    assert p.returncode == 0, p.stderr
    st = json.loads(p.stdout)
    assert (st["run_id"], st["status"], st["srid"]) == (run_id, "queued", 25832)
    assert st["params"]["weight"] == "linear"
    p = collar("worker", "--once", dsn=dsn)
    assert p.returncode == 0, p.stderr
    assert "worked 1 run(s)" in p.stdout
    st = json.loads(collar("status", str(run_id), dsn=dsn).stdout)
    assert (st["status"], st["step"], st["progress"]) == ("done", "done", 1.0)
    assert st["counts"]["transition_faces"] > 0
    assert "report" not in st
    # nothing left to do
    p = collar("worker", "--once", dsn=dsn)
    assert p.returncode == 0 and "worked 0 run(s)" in p.stdout
    # a done run cannot be cancelled: CL040 as one line, non-zero exit
    p = collar("cancel", str(run_id), dsn=dsn)
    line = _one_error_line(p)
    assert "already done" in line


def test_build_errors_are_one_line_with_the_hint(db: psycopg.Connection, dsn: str) -> None:
    p = collar("build", "--hr", "nope", "--lr", "nada", dsn=dsn)
    line = _one_error_line(p)
    assert 'HR model "nope" not found' in line and "hint:" in line
    assert p.returncode == 3  # ModelNotFoundError is a DatabaseError
    for command in ("status", "cancel", "qgis"):  # an unknown run: the same one-line input error (exit 2)
        p = collar(command, "424242", *(["-o", "/tmp/never.qgz"] if command == "qgis" else []), dsn=dsn)
        assert "424242 does not exist" in _one_error_line(p), command
        assert p.returncode == 2, command


def test_snap_tolerance_option_lets_loosely_drawn_borders_load(dsn: str, tmp_path: Path) -> None:
    """A border drawn 8 cm off the HR vertices fails with the default 5 cm and loads with --snap 0.1."""
    from collar.ply import write_ply

    case = synthetic.annulus_case()
    write_ply(tmp_path / "hr.ply", TriMesh(case.hr_xyz, case.hr_faces))
    ring = case.inner_xy[0] + np.array([0.08, 0.0])
    pts = [[float(x), float(y)] for x, y in ring] + [[float(ring[0, 0]), float(ring[0, 1])]]
    gj = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"role": "inner"}, "geometry": {"type": "LineString", "coordinates": pts}}]}
    (tmp_path / "b.geojson").write_text(json.dumps(gj))
    base = [sys.executable, "-m", "collar.cli", "-q"]
    assert subprocess.run(base + ["load", "hr", str(tmp_path / "hr.ply"), "--name", "snapme", "--dsn", dsn],
                          capture_output=True, text=True).returncode == 0
    res = subprocess.run(base + ["borders", "load", "snapme", str(tmp_path / "b.geojson"), "--dsn", dsn],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "snap tolerance 0.05" in res.stderr
    res = subprocess.run(base + ["borders", "load", "snapme", str(tmp_path / "b.geojson"), "--snap", "0.1", "--dsn", dsn],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


# One zone-B face moved by 1 mm in the integrated model the checks see: a broken invariant.
_INJECT_DEFECT = """
import sys
import numpy as np
import collar.worker as w
from collar.integrate import PART_LR

real = w.assemble_integrated

def moved_zone_b_face(*args, **kwargs):
    integrated, *rest = real(*args, **kwargs)
    lr = integrated.face_data["part"] == PART_LR
    elsewhere = np.zeros(integrated.n_vertices, bool)
    elsewhere[integrated.faces[~lr].ravel()] = True
    v = next(i for i in integrated.faces[lr].ravel() if not elsewhere[i])  # a vertex of zone B only
    integrated.vertices[v, 2] += 1e-3
    return (integrated, *rest)

w.assemble_integrated = moved_zone_b_face
from collar.cli import main
sys.argv = ["collar", *sys.argv[1:]]
main()
"""


def test_a_broken_invariant_fails_the_run_with_exit_4_and_no_view(tmp_path: Path, dsn: str, db: psycopg.Connection) -> None:
    """Issue 8: an injected defect (one zone-B face moved) ends the run failed, names the check,
    keeps the rows under the run id and publishes no integrated view; `collar run` exits 4."""
    env = {k: v for k, v in os.environ.items() if k not in ("COLLAR_DSN", "PGHOST", "PGDATABASE", "PGSERVICE", "PGPORT")}
    p = subprocess.run([sys.executable, "-c", _INJECT_DEFECT, "run", "--hr", str(SAMPLE / "hr.ply"),
                        "--lr", str(SAMPLE / "lr.ply"), "--borders", str(SAMPLE / "borders.geojson"),
                        "--out", str(tmp_path / "out"), "--srid", str(SAMPLE_SRID), "--dsn", dsn],
                       capture_output=True, text=True, timeout=180, env=env)
    assert p.returncode == 4, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("collar: error: run ") and "failed: invariant zone_b_unchanged failed" in last, p.stderr
    run_id, status, error, report, warnings = db.execute(
        "SELECT run_id, status, error, report, warnings FROM model.runs ORDER BY run_id DESC LIMIT 1").fetchone()
    assert status == "failed" and error.startswith("invariant zone_b_unchanged failed: value "), error
    assert " > limit 0 at " in error and "(and" not in error
    assert warnings == 0 and report["invariants_passed"] is False
    assert {c["name"] for c in report["checks"] if c["passed"] is False} == {"zone_b_unchanged"}
    # the rows stay for inspection, no integrated view is published
    n = db.execute("SELECT count(*) FROM model.transition_faces WHERE run_id = %s", (run_id,)).fetchone()[0]
    assert n == report["counts"]["transition_faces"] > 0
    views = db.execute("SELECT count(*) FROM pg_views WHERE schemaname = 'model' AND viewname = %s",
                       (f"run_{run_id}_integrated",)).fetchone()[0]
    assert views == 0
    assert not (tmp_path / "out" / "integrated.ply").exists()
