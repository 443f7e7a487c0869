"""The demo run seen through real clients: GDAL's ogrinfo / ogr2ogr, QGIS (PyQGIS, headless) and
headless Chromium on report.html. One QGIS subprocess checks everything QGIS-side (it takes
~7 s to start); tests/gis/qgis_check.py only observes, the assertions are here."""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import psycopg
import pytest
from gis_support import Demo, client_missing, collar_cli, which

from collar.integrate import PART_COLOURS, PART_HR, PART_LR, PART_TRANSITION

QGIS_PYTHON = "/usr/bin/python3"  # Debian's QGIS bindings import there only, not in the venv
HERE = Path(__file__).resolve().parent
RUN_LAYERS = ("integrated", "transition_faces", "transition_points", "borders")


def _pg(demo: Demo) -> str:
    c = demo.conninfo
    return f"PG:dbname={c['dbname']} host={c['host']} port={c['port']} user={c['user']}"


def _expected_counts(demo: Demo) -> dict[str, int]:
    """Feature counts per layer from the run's report (and the model registry for whole models)."""
    rep = demo.report
    with psycopg.connect(demo.url) as conn:
        n_borders = conn.execute(
            "SELECT count(*) FROM hr_model.borders b JOIN model.runs r ON r.hr_model_id = b.model_id "
            "AND r.border_set = b.border_set WHERE r.run_id = %s", (demo.run_id,)).fetchone()[0]
        hr_faces = conn.execute("SELECT n_faces FROM hr_model.models WHERE name = 'demo_hr'").fetchone()[0]
        lr_faces = conn.execute("SELECT n_faces FROM lr_model.models WHERE name = 'demo_lr'").fetchone()[0]
    r = f"model.run_{demo.run_id}_"
    return {r + "integrated": rep["integrated"]["faces"], r + "transition_faces": rep["counts"]["transition_faces"],
            r + "transition_points": rep["counts"]["transition_vertices"], r + "borders": n_borders,
            "hr_model.demo_hr_faces": hr_faces, "lr_model.demo_lr_faces": lr_faces}


def _ogrinfo_summary(source: str, layer: str) -> tuple[str, str]:
    p = subprocess.run([which("ogrinfo"), "-ro", "-so", source, layer], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return p.stdout, p.stderr


@pytest.fixture(scope="module")
def gpkg(demo: Demo, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run's layers copied by name into a GeoPackage with ogr2ogr."""
    out = tmp_path_factory.mktemp("gpkg") / "run.gpkg"
    p = subprocess.run([which("ogr2ogr"), "-f", "GPKG", str(out), _pg(demo), *_expected_counts(demo)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "Warning" not in p.stderr, p.stderr
    return out


def test_gdal_lists_the_layers_by_name_and_copies_them_to_geopackage(demo: Demo, gpkg: Path) -> None:
    listing = subprocess.run([which("ogrinfo"), "-ro", "-q", _pg(demo)], capture_output=True, text=True).stdout
    expected = _expected_counts(demo)
    for name in expected:
        assert re.search(rf"^\d+: {re.escape(name)} \(3D ", listing, re.M), f"{name} not listed:\n{listing}"
    for name, count in expected.items():
        info, err = _ogrinfo_summary(_pg(demo), name)
        assert "Warning" not in err, err  # no "multi-column primary key" on the layers a user opens
        assert "FID Column = ogc_fid" in info
        assert re.search(r"^Geometry: 3D ", info, re.M)
        assert f"Feature Count: {count}\n" in info
        assert f'ID["EPSG",{demo.srid}]]' in info.replace("\n", "").replace(" ", "")
        ginfo, gerr = _ogrinfo_summary(str(gpkg), name)
        assert re.search(r"^Geometry: 3D ", ginfo, re.M), ginfo
        assert f"Feature Count: {count}\n" in ginfo
        assert f'ID["EPSG",{demo.srid}]]' in ginfo.replace("\n", "").replace(" ", "")


def _hex(rgb) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


def _near(img: np.ndarray, rgb, tol: float = 40.0) -> float:
    """Fraction of the picture's pixels within ``tol`` (RGB distance) of a colour."""
    d = np.linalg.norm(img[:, :, :3].astype(np.float64) - np.asarray(rgb, dtype=np.float64), axis=2)
    return float((d < tol).mean())


def test_qgis_opens_project_browser_and_geopackage_valid_styled_in_crs(demo: Demo, gpkg: Path, tmp_path: Path) -> None:
    if not Path(QGIS_PYTHON).exists() or subprocess.run([QGIS_PYTHON, "-c", "import qgis.core"],
                                                         capture_output=True).returncode:
        client_missing("PyQGIS (python3-qgis)")
    project = tmp_path / "run.qgz"
    p = collar_cli("qgis", str(demo.run_id), "-o", str(project), "--dsn", demo.url)
    assert p.returncode == 0, p.stderr
    expected = _expected_counts(demo)
    spec = {"project": str(project), "png": str(tmp_path / "render.png"), "profile": str(tmp_path / "profile"),
            "connection": demo.conninfo, "browse": [n.split(".", 1) for n in expected] + [["hr_model", "demo_hr_borders"]],
            "gpkg": str(gpkg), "gpkg_layers": list(expected)}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    runtime = tmp_path / "xdg"
    runtime.mkdir(mode=0o700)
    env = {**os.environ, "QT_QPA_PLATFORM": "offscreen", "XDG_RUNTIME_DIR": str(runtime), "PGUSER": demo.conninfo["user"]}
    env.pop("PYTHONPATH", None)
    q = subprocess.run([QGIS_PYTHON, str(HERE / "qgis_check.py"), str(tmp_path / "spec.json")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert q.returncode == 0, q.stderr[-3000:]
    seen = json.loads(q.stdout.strip().splitlines()[-1])
    epsg = f"EPSG:{demo.srid}"

    # the project: opens, in the model's CRS, every layer valid, typed, keyed, counted, styled
    assert seen["project_read"] and seen["project_crs"] == epsg
    layers = {lyr["name"]: lyr for lyr in seen["project_layers"]}
    assert len(layers) == 6
    for lyr in layers.values():
        assert lyr["valid"], lyr
        assert lyr["crs"] == epsg and lyr["has_z"] and lyr["wkb"].endswith("Z")
        assert lyr["key"] == ["ogc_fid"]
        assert lyr["styles"], lyr["name"]
    by_table = {n.split(".", 1)[1]: n for n in expected}
    integrated = next(v for k, v in layers.items() if "integrated" in k)
    assert integrated["count"] == expected[by_table[f"run_{demo.run_id}_integrated"]]
    assert integrated["renderer"] == "categorizedSymbol" and integrated["attr"] == "part"
    colours = {c["value"]: c["color"] for c in integrated["classes"]}
    assert colours == {"lr": _hex(PART_COLOURS[PART_LR]), "transition": _hex(PART_COLOURS[PART_TRANSITION]),
                       "hr": _hex(PART_COLOURS[PART_HR])}
    faces = next(v for k, v in layers.items() if k.endswith("transition faces"))
    assert faces["count"] == demo.report["counts"]["transition_faces"]
    assert faces["renderer"] == "graduatedSymbol" and faces["attr"] == "d_n"
    assert "0 = outer border" in faces["classes"][0]["label"] and "1 = inner border" in faces["classes"][-1]["label"]
    assert set(faces["styles"]) == {"d_n", "lambda", "eps", "dz"}
    points = next(v for k, v in layers.items() if k.endswith("transition vertices"))
    assert points["count"] == demo.report["counts"]["transition_vertices"]
    borders = next(v for k, v in layers.items() if "borders" in k)
    assert borders["renderer"] == "categorizedSymbol" and borders["attr"] == "role"
    assert sorted(seen["visible"]) == sorted([k for k in layers if "integrated" in k or "borders" in k])

    # the render: non-empty, in the three parts' colours
    assert seen["render_saved"] and not seen["render_errors"]
    import matplotlib.image

    img = (matplotlib.image.imread(spec["png"]) * 255).astype(np.uint8)
    assert img.shape[:2] == (800, 800)
    for part in (PART_LR, PART_TRANSITION, PART_HR):
        assert _near(img, PART_COLOURS[part]) > 0.01, f"part {part} colour missing from the render"

    # the browser: the layer items a user adds, valid with the CRS, the key and the stored default style
    renderer = {"integrated": "categorizedSymbol", "transition_faces": "graduatedSymbol",
                "transition_points": "graduatedSymbol", "borders": "categorizedSymbol"}
    for name, got in seen["browser"].items():
        assert got["valid"], got
        assert got["crs"] == epsg and got["has_z"] and got["key"] == ["ogc_fid"], got
        if name in expected:
            assert got["count"] == expected[name], name
        what = name.split(".", 1)[1].split("_", 2)[-1] if name.startswith("model.") else None
        if what in renderer:
            assert got["renderer"] == renderer[what], name
        assert got["field_comments"].get("ogc_fid"), name  # column comments reach QGIS
    comments = seen["browser"][f"model.run_{demo.run_id}_transition_faces"]["field_comments"]
    assert "1 = HR height" in comments["lambda"] and "1 at the inner border" in comments["d_n"] and comments["eps"]

    # the GeoPackage ogr2ogr wrote
    for name, count in expected.items():
        got = seen["gpkg"][name]
        assert got["valid"] and got["crs"] == epsg and got["has_z"] and got["count"] == count, got
    print(f"QGIS {seen['qgis']}")


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if (path := __import__("shutil").which(name)):
            return path
    client_missing("chromium")
    raise AssertionError


def test_report_page_renders_in_headless_chromium_with_every_picture(demo: Demo, tmp_path: Path) -> None:
    page = demo.out / "report.html"
    assert page.exists()
    url = page.as_uri()
    dom = subprocess.run([_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile1'}", "--dump-dom", url],
                         capture_output=True, text=True, timeout=120)
    n_img = len(re.findall(r"<img ", page.read_text()))
    assert n_img >= 4  # relief, plan view, d_n map, density (+ the simplification curve)
    assert f'data-images="{n_img}/{n_img}"' in dom.stdout, dom.stdout[:500]
    for check in demo.report["checks"]:
        assert check["name"] in dom.stdout
    shot = tmp_path / "report.png"
    subprocess.run([_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile2'}", "--window-size=1200,3000",
                    f"--screenshot={shot}", url], capture_output=True, text=True, timeout=120)
    import matplotlib.image

    img = (matplotlib.image.imread(shot) * 255).astype(np.uint8)
    assert img.shape[0] == 3000 and img.shape[1] == 1200
    assert img[:, :, :3].std() > 20  # not a blank page
    assert _near(img, PART_COLOURS[PART_TRANSITION], tol=60) > 0.005  # the pictures are on it
