"""The catalogue of bad input: every kind gets its one clear line (or SQLSTATE), the exit code of
docs/errors.md, and leaves the database exactly as it was.

One database state for all kinds (a loaded case with a done run costs seconds); each kind runs
the real CLI entry point in-process (``collar.cli.main``) or a SQL statement, and is checked for
message, exit code and unchanged row counts. Failures are collected so one run lists them all.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import psycopg
import pytest

from collar.cli import main
from collar.db import runs
from collar.db.borders import load_borders_file
from collar.db.meshes import load_mesh
from collar.mesh import TriMesh
from collar.ply import write_ply
from collar.worker import run_worker
from collar_testing import synthetic
from collar_testing.broken import duplicate_at, fin_at
from collar_testing.pipeline import load_case, rings_geojson

SRID = 25832
COUNTED = ("hr_model.models", "lr_model.models", "hr_model.points", "hr_model.faces", "lr_model.points",
           "lr_model.faces", "hr_model.borders", "model.runs", "model.run_results", "model.transition_faces",
           "hr_model.mesh_problems")


@dataclass
class Kind:
    name: str
    argv: list[str] | None  # CLI arguments (--dsn is added), or None for SQL
    expect: str  # substring of the error line (CLI) or the SQLSTATE (SQL)
    code: int = 2  # exit code (docs/errors.md); SQL kinds: unused
    sql: str | None = None
    usage: bool = False  # a click usage error (its own multi-line format, exit 2)


def _ply(path: Path, header_extra: str, vertices: list[str], faces: list[str], *, vprops: str = "",
         fprops: str = "property list uchar int vertex_indices\n") -> Path:
    text = ("ply\nformat ascii 1.0\n" + f"element vertex {len(vertices)}\n"
            "property double x\nproperty double y\nproperty double z\n" + vprops
            + (f"element face {len(faces)}\n" + fprops if faces is not None else "") + header_extra
            + "end_header\n" + "\n".join(vertices + faces) + "\n")
    path.write_text(text)
    return path


SQUARE = ["0 0 0", "1 0 0", "1 1 0", "0 1 0"]


def _files(tmp: Path) -> dict[str, Path]:
    f: dict[str, Path] = {}
    f["good"] = _ply(tmp / "good.ply", "", SQUARE, ["3 0 1 2", "3 0 2 3"])
    f["folder"] = tmp / "folder.ply"
    f["folder"].mkdir()
    (tmp / "text.ply").write_text("solid ascii stl\n")
    f["text"] = tmp / "text.ply"
    good = f["good"].read_bytes()
    (tmp / "truncated.ply").write_bytes(good.replace(b"format ascii 1.0", b"format binary_little_endian 1.0")[:-30])
    f["truncated"] = tmp / "truncated.ply"
    (tmp / "badheader.ply").write_text("ply\nformat ascii 1.0\nelement vertex many\nend_header\n")
    f["badheader"] = tmp / "badheader.ply"
    (tmp / "novertex.ply").write_text("ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n0\n")
    f["novertex"] = tmp / "novertex.ply"
    (tmp / "noz.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                                 "end_header\n0 0\n")
    f["noz"] = tmp / "noz.ply"
    f["nan"] = _ply(tmp / "nan.ply", "", ["0 0 nan", *SQUARE[1:]], ["3 0 1 2"])
    f["index"] = _ply(tmp / "index.ply", "", SQUARE, ["3 0 1 9"])
    f["degenerate"] = _ply(tmp / "degenerate.ply", "", SQUARE, ["3 0 1 1", "3 0 2 3"])
    f["nonconvex"] = _ply(tmp / "nonconvex.ply", "", ["0 0 0", "2 0 0", "1 0.2 0", "1 2 0"], ["4 0 1 2 3"])
    f["nofaces"] = _ply(tmp / "nofaces.ply", "", SQUARE, [])
    f["huge"] = _ply(tmp / "huge.ply", "", ["0 0 0", "1e300 0 0", "1e300 1e300 0"], ["3 0 1 2"])
    f["redfloat"] = _ply(tmp / "redfloat.ply", "", [v + " 300.7" for v in SQUARE], ["3 0 1 2"],
                         vprops="property float red\n")
    f["redshort"] = _ply(tmp / "redshort.ply", "", [v + " 300" for v in SQUARE], ["3 0 1 2"],
                         vprops="property short red\n")
    f["twoverts"] = _ply(tmp / "twoverts.ply", "", SQUARE, ["2 0 1"])
    f["nolist"] = _ply(tmp / "nolist.ply", "", SQUARE, ["0"], fprops="property int flag\n")
    f["lr_other"] = _ply(tmp / "lr_other.ply", "", SQUARE, ["3 0 1 2"])

    def geo(obj: object, name: str) -> Path:
        (tmp / name).write_text(obj if isinstance(obj, str) else json.dumps(obj))
        return tmp / name

    ring = [[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]

    def feat(role: str | None, geom: dict | None) -> dict:
        return {"type": "Feature", "properties": {} if role is None else {"role": role}, "geometry": geom}

    f["geo_notjson"] = geo("{not json", "notjson.geojson")
    f["geo_notfc"] = geo({"type": "Feature"}, "notfc.geojson")
    f["geo_norole"] = geo({"type": "FeatureCollection", "features": [feat(None, {"type": "LineString", "coordinates": ring})]},
                          "norole.geojson")
    f["geo_twoouter"] = geo({"type": "FeatureCollection", "features": [
        feat("inner", {"type": "LineString", "coordinates": ring}), feat("outer", {"type": "LineString", "coordinates": ring}),
        feat("outer", {"type": "LineString", "coordinates": ring})]}, "twoouter.geojson")
    f["geo_noinner"] = geo({"type": "FeatureCollection", "features": [feat("outer", {"type": "LineString", "coordinates": ring})]},
                           "noinner.geojson")
    f["geo_point"] = geo({"type": "FeatureCollection", "features": [feat("inner", {"type": "Point", "coordinates": [0, 0]})]},
                         "point.geojson")
    f["geo_open"] = geo({"type": "FeatureCollection", "features": [feat("inner", {"type": "LineString", "coordinates": ring[:-1]})]},
                        "open.geojson")
    f["geo_hole"] = geo({"type": "FeatureCollection", "features": [
        feat("inner", {"type": "Polygon", "coordinates": [ring, [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, -0.5]]]})]},
        "hole.geojson")
    f["geo_crs"] = geo({"type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::4326"}},
                        "features": [feat("inner", {"type": "LineString", "coordinates": ring})]}, "crs.geojson")
    f["geo_nan"] = geo('{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"role": "inner"}, '
                       '"geometry": {"type": "LineString", "coordinates": [[0, 0], [NaN, 1], [1, 1], [0, 0]]}}]}', "nan.geojson")
    f["geo_far"] = geo({"type": "FeatureCollection", "features": [feat("inner", {"type": "LineString", "coordinates": [
        [1000, 1000], [1001, 1000], [1001, 1001], [1000, 1000]]})]}, "far.geojson")
    f["geo_props"] = geo({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": [1],
                                                                      "geometry": None}]}, "props.geojson")
    f["outfile"] = tmp / "out.txt"
    f["outfile"].write_text("not a folder")
    return f


def _kinds(f: dict[str, Path], ids: dict[str, int], tmp: Path) -> list[Kind]:
    g, rid = str(f["good"]), ids["run"]
    K = Kind
    return [
        # -- PLY -------------------------------------------------------------------------------
        K("missing file", ["load", "hr", str(tmp / "nope.ply"), "--name", "x"], "no such file"),
        K("folder as PLY", ["load", "hr", str(f["folder"]), "--name", "x"], "is a folder, not a PLY file"),
        K("not a PLY", ["load", "hr", str(f["text"]), "--name", "x"], "not a PLY file"),
        K("truncated body", ["load", "hr", str(f["truncated"]), "--name", "x"], "truncated or malformed"),
        K("malformed header", ["load", "hr", str(f["badheader"]), "--name", "x"], "malformed PLY header"),
        K("no vertex element", ["load", "hr", str(f["novertex"]), "--name", "x"], "no 'vertex' element"),
        K("no z coordinate", ["load", "hr", str(f["noz"]), "--name", "x"], "lacks coordinate(s) z"),
        K("NaN coordinate", ["load", "lr", str(f["nan"]), "--name", "x"], "NaN or infinite coordinates"),
        K("face index out of range", ["load", "hr", str(f["index"]), "--name", "x"], "vertex indices outside 0..3"),
        K("degenerate face", ["load", "hr", str(f["degenerate"]), "--name", "x"], "1 degenerate faces"),
        K("non-convex polygon", ["load", "hr", str(f["nonconvex"]), "--name", "x"], "polygon faces are not convex"),
        K("vertex-only model", ["load", "hr", str(f["nofaces"]), "--name", "x"], "has no faces (4 vertices only)"),
        K("coordinates x 1e300", ["load", "lr", str(f["huge"]), "--name", "x"], "coordinates beyond ±1e+10"),
        K("float colour 300.7", ["load", "hr", str(f["redfloat"]), "--name", "x"], "'red' holds non-integer values"),
        K("colour 300", ["load", "hr", str(f["redshort"]), "--name", "x"], "'red' has values outside 0..255"),
        K("face of 2 vertices", ["load", "hr", str(f["twoverts"]), "--name", "x"], "fewer than 3 vertices"),
        K("face without index list", ["load", "hr", str(f["nolist"]), "--name", "x"], "no vertex_indices list"),
        # -- names -----------------------------------------------------------------------------
        K("empty name", ["load", "hr", g, "--name", ""], "HR model name is empty"),
        K("100k-character name", ["load", "hr", g, "--name", "n" * 100_000], "100000 characters long"),
        K("name with a newline", ["load", "lr", g, "--name", "a\nb"], "contains control characters"),
        K("name with blanks around", ["load", "lr", g, "--name", " padded "], "begins or ends with blanks"),
        K("name already loaded", ["load", "hr", g, "--name", "case_hr"], "already loaded", 3),
        K("replace a model with runs", ["load", "hr", g, "--name", "case_hr", "--replace"],
          f"has 1 run(s) with results: {rid}", 3),
        K("--cascade without --replace", ["load", "hr", g, "--name", "y", "--cascade"], "--cascade only goes with --replace",
          usage=True),
        K("border set name with a newline", ["borders", "load", "case_hr", str(f["geo_open"]), "--set", "a\tb"],
          "border set name 'a\\tb' contains control characters"),
        # -- SRIDs -----------------------------------------------------------------------------
        K("unknown SRID", ["load", "hr", g, "--name", "x", "--srid", "990099"], "unknown SRID 990099"),
        K("HR and LR SRIDs differ", ["build", "--hr", "case_hr", "--lr", "other_lr"], "different coordinate systems"),
        K("GeoJSON crs of another SRID", ["borders", "load", "case_hr", str(f["geo_crs"])],
          "is in EPSG:4326 but the HR model is in EPSG:25832"),
        # -- borders ---------------------------------------------------------------------------
        K("borders file missing", ["borders", "load", "case_hr", str(tmp / "nope.geojson")], "cannot read border file"),
        K("borders not JSON", ["borders", "load", "case_hr", str(f["geo_notjson"])], "is not GeoJSON (JSON error"),
        K("borders not a FeatureCollection", ["borders", "load", "case_hr", str(f["geo_notfc"])],
          "is not a GeoJSON FeatureCollection"),
        K("border without role", ["borders", "load", "case_hr", str(f["geo_norole"])], "has no valid 'role' property"),
        K("two outer borders", ["borders", "load", "case_hr", str(f["geo_twoouter"])], "has 2 outer borders"),
        K("no inner border", ["borders", "load", "case_hr", str(f["geo_noinner"])], "has no inner border"),
        K("Point border", ["borders", "load", "case_hr", str(f["geo_point"])], "unsupported geometry type 'Point'"),
        K("open LineString", ["borders", "load", "case_hr", str(f["geo_open"])], "LineString is not closed"),
        K("Polygon with a hole", ["borders", "load", "case_hr", str(f["geo_hole"])], "Polygon has 1 hole(s)"),
        K("NaN in a border", ["borders", "load", "case_hr", str(f["geo_nan"])], "coordinates contain NaN or infinity"),
        K("properties not an object", ["borders", "load", "case_hr", str(f["geo_props"])], "'properties' is not an object"),
        K("border far from the HR mesh", ["borders", "load", "case_hr", str(f["geo_far"])], "from the nearest HR vertex"),
        K("borders of an unknown HR model", ["borders", "load", "ghost", str(f["geo_open"])], "HR model 'ghost' not found", 3),
        K("border set exists", ["borders", "load", "case_hr", str(f["geo_case"])],
          "already has a border set 'default'"),
        K("neither file nor table", ["borders", "load", "case_hr"], "give either a GeoJSON FILE or --from-table", usage=True),
        # -- parameters ------------------------------------------------------------------------
        K("build on an unknown HR model", ["build", "--hr", "ghost", "--lr", "case_lr"], 'HR model "ghost" not found', 3),
        K("unknown weight", ["build", "--hr", "case_hr", "--lr", "case_lr", "--weight", "cubic"], 'unknown weight "cubic"'),
        K("power weight without exponent", ["build", "--hr", "case_hr", "--lr", "case_lr", "--weight", "power:0"],
          'unknown weight "power:0"'),
        K("sigma-h strategy without sigma_h", ["build", "--hr", "case_hr", "--lr", "case_lr", "--eps-strategy", "sigma-h"],
          "needs a finite non-negative sigma_h"),
        K("unknown border set", ["build", "--hr", "case_hr", "--lr", "case_lr", "--set", "nope"], 'has no outer border in border set "nope"'),
        K("duplicate vertex in the collar", ["build", "--hr", "dup_hr", "--lr", "case_lr"],
          'HR model "dup_hr" has mesh problems in the collar of border set "default": 1 duplicate vertices'),
        K("one-shot run with a duplicate vertex in the collar",
          ["run", "--hr", str(tmp / "dup_hr.ply"), "--lr", str(tmp / "case_lr.ply"), "--borders", str(f["geo_case"]),
           "--srid", str(SRID), "--hr-name", "oneshot_hr", "--lr-name", "oneshot_lr", "--out", str(tmp / "oneshot")],
          'HR model "oneshot_hr" has mesh problems in the collar'),
        K("non-manifold edge in the collar", ["build", "--hr", "fin_hr", "--lr", "case_lr"],
          'HR model "fin_hr" has mesh problems in the collar of border set "default": 1 non-manifold edges'),
        K("negative --snap", ["borders", "load", "case_hr", str(f["geo_open"]), "--snap", "-1"], "must be a positive distance",
          usage=True),
        # -- CLI misuse ------------------------------------------------------------------------
        K("status of an unknown run", ["status", "99999"], "run 99999 does not exist"),
        K("cancel an unknown run", ["cancel", "99999"], "run 99999 does not exist"),
        K("cancel a done run", ["cancel", str(rid)], f"run {rid} is already done"),
        K("export an unknown model", ["export", "lr", "ghost", "-o", str(tmp / "g.ply")], 'LR model "ghost" not found', 3),
        K("export to a folder", ["export", "lr", "case_lr", "-o", str(tmp)], "is a folder"),
        K("run --out a file", ["run", "--hr", g, "--lr", g, "--borders", str(f["geo_open"]), "--out", str(f["outfile"])],
          "is a file, not a folder"),
        K("port out of range", ["db", "up", "--port", "99999"], "99999 is not in the range", usage=True),
        K("unknown model kind", ["load", "xx", g, "--name", "x"], "'xx' is not one of", usage=True),
        K("unreachable database", ["models", "--dsn", "postgresql://postgres@127.0.0.1:1/collar"],
          "cannot connect to the database", 3),
        # -- SQL -------------------------------------------------------------------------------
        K("NULL weight (SQL)", None, "22023", sql="SELECT model.build_transition('case_hr', 'case_lr', weight => NULL)"),
        K("NULL density_floor (SQL)", None, "22023",
          sql="SELECT model.build_transition('case_hr', 'case_lr', density_floor => NULL)"),
        K("NULL cascade (SQL)", None, "22004", sql="SELECT model.drop_model('lr', 'case_lr', cascade => NULL)"),
        K("drop a model with runs (SQL)", None, "CL012", sql="SELECT model.drop_model('hr', 'case_hr')"),
        K("DELETE a model with runs (SQL)", None, "23503", sql="DELETE FROM lr_model.models WHERE name = 'case_lr'"),
        K("name with a newline (SQL)", None, "23514", sql="INSERT INTO hr_model.models (name, srid) VALUES (E'a\\nb', 0)"),
        K("cancel an unknown run (SQL)", None, "CL040", sql="SELECT model.cancel_run(99999)"),
        K("mesh problem in the collar (SQL)", None, "CL032", sql="SELECT model.build_transition('fin_hr', 'case_lr')"),
        K("unknown eps_strategy (SQL)", None, "22023",
          sql="SELECT model.build_transition('case_hr', 'case_lr', eps_strategy => 'magic')"),
    ]


def _counts(conn: psycopg.Connection) -> dict[str, int]:
    conn.rollback()
    out = {t: conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in COUNTED}
    conn.rollback()
    return out


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    capsys.readouterr()
    old = sys.argv
    sys.argv = ["collar", *argv]
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = int(exc.code or 0)
    finally:
        sys.argv = old
    return code, capsys.readouterr().err


def test_every_bad_input_gets_one_line_its_exit_code_and_changes_nothing(
        db: psycopg.Connection, dsn: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    case = synthetic.annulus_case(r_in=3.0, r_out=6.0, h=0.5, lr_spacing=2.0)
    load_case(db, TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
              rings_geojson(case.outer_xy, case.inner_xy), srid=SRID)
    load_mesh(db, "lr", TriMesh(case.lr_xyz, case.lr_faces), "other_lr", srid=25833)
    for name, broken in (("dup_hr", duplicate_at), ("fin_hr", fin_at)):  # one mesh problem in the collar each
        load_mesh(db, "hr", broken(TriMesh(case.hr_xyz, case.hr_faces), 4.5), name, srid=SRID)
        load_borders_file(db, name, rings_geojson(case.outer_xy, case.inner_xy))
    run_id = runs.build_transition(db, "case_hr", "case_lr")
    assert run_worker(dsn, once=True) == 1
    files = _files(tmp_path)
    files["geo_case"] = tmp_path / "case.geojson"
    files["geo_case"].write_text(json.dumps(rings_geojson(case.outer_xy, case.inner_xy)))
    write_ply(tmp_path / "dup_hr.ply", duplicate_at(TriMesh(case.hr_xyz, case.hr_faces), 4.5))
    write_ply(tmp_path / "case_lr.ply", TriMesh(case.lr_xyz, case.lr_faces))
    kinds = _kinds(files, {"run": run_id}, tmp_path)
    monkeypatch.setenv("COLLAR_DSN", dsn)
    monkeypatch.setenv("COLLAR_DATA_DIR", str(tmp_path / "no-cluster"))  # never the embedded cluster
    before = _counts(db)
    wrong: list[tuple] = []
    for k in kinds:
        if k.argv is None:
            try:
                db.execute(k.sql)
                got = "accepted"
            except psycopg.Error as exc:
                got = exc.diag.sqlstate or "?"
            db.rollback()
            if got != k.expect:
                wrong.append((k.name, got))
        else:
            code, err = _cli(k.argv, capsys)
            lines = [ln for ln in err.splitlines() if ln.strip()]
            errors = [ln for ln in lines if ln.startswith("collar: error: ")]
            if k.usage:
                ok = code == 2 and "Error:" in err and k.expect in err
            else:
                ok = code == k.code and len(errors) == 1 and k.expect in errors[0]
            if not ok or "Traceback" in err:
                wrong.append((k.name, code, err[-400:]))
        after = _counts(db)
        if after != before:
            wrong.append((k.name, "changed the database", {t: (before[t], after[t]) for t in COUNTED if before[t] != after[t]}))
            before = after
    assert len(kinds) >= 40
    assert wrong == [], "\n".join(map(repr, wrong))
    print(f"\nerror catalogue: {len(kinds)} kinds")
