"""Sample cases from real DEMs: reproducible, georeferenced, overlapping, borders on HR edges."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from collar import samples
from collar.errors import BorderError, InputError
from collar.locate import PlanLocator
from collar.mesh import boundary_edges, signed_area_2d
from collar_testing.bundled import build_bundled_sample
from collar_testing.cases import loops_from_edges, make_case, write_case
from collar_testing.dem import load_dem
from collar_testing.scan import make_scan_case
from collar_testing.shared import require_shared

MINNESOTA = "dem_minnesota_1m.npz"
STHELENS = "dem_sthelens_30m.npz"


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def assert_borders_follow_hr(case: samples.Case) -> None:
    hr = case.hr
    und = {tuple(sorted(e)) for e in boundary_edges(hr.faces).tolist()}
    all_edges = {tuple(sorted(e)) for e in np.concatenate([hr.faces[:, [0, 1]], hr.faces[:, [1, 2]], hr.faces[:, [2, 0]]]).tolist()}
    feats = {f["properties"]["role"]: f for f in case.borders["features"] if f["properties"]["role"] == "outer"}
    inner = [f for f in case.borders["features"] if f["properties"]["role"] == "inner"]
    assert len(inner) == len(case.inner_loops)
    for feat, loop in zip(inner, case.inner_loops):
        idx = np.array(feat["properties"]["hr_vertex_index"])
        assert (idx == loop).all()
        ring = np.array(feat["geometry"]["coordinates"][0])
        assert (ring[0] == ring[-1]).all()
        # exact HR vertex coordinates, every segment an HR edge, counter-clockwise
        assert (ring[:-1] == hr.vertices[loop]).all()
        assert all(tuple(sorted(e)) in all_edges for e in zip(loop.tolist(), np.roll(loop, -1).tolist()))
        x, y = ring[:, 0] - ring[0, 0], ring[:, 1] - ring[0, 1]
        assert 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0
    # zone A is what the inner loops enclose, found topologically
    assert (samples.faces_inside_loops(hr.faces, case.inner_loops) == case.hr_object_face).all()
    outer = feats["outer"]
    if case.meta["outer"] == "hr_boundary":
        loop = np.array(outer["properties"]["hr_vertex_index"])
        assert all(tuple(sorted(e)) in und for e in zip(loop.tolist(), np.roll(loop, -1).tolist()))
        hr_outer = [lp for lp in loops_from_edges(boundary_edges(hr.faces)) if loop[0] in lp][0]
        assert len(loop) == len(hr_outer) and set(loop.tolist()) == set(hr_outer.tolist())


def assert_overlap(case: samples.Case) -> None:
    hr, lr = case.hr, case.lr
    collar = hr.vertices[np.unique(hr.faces[~case.hr_object_face])]
    loc = PlanLocator(lr.vertices, lr.faces)
    z_lr = loc.z(collar[:, :2])
    assert np.isfinite(z_lr).all(), "LR does not cover every HR collar vertex"
    # LR reaches well beyond the HR patch on every side
    hmin, hmax = hr.vertices[:, :2].min(0), hr.vertices[:, :2].max(0)
    lmin, lmax = lr.vertices[:, :2].min(0), lr.vertices[:, :2].max(0)
    sp = case.meta["lr"]["spacing"]
    assert (hmin - lmin >= 2 * sp).all() and (lmax - hmax >= 2 * sp).all()
    # the co-registration error shows in the collar: HR - LR minus the tilt ~ z_offset
    co = case.meta["co_registration"]
    tx, ty = np.tan(np.radians(co["tilt_deg"]))
    tilt = tx * (collar[:, 0] - co["about"][0]) + ty * (collar[:, 1] - co["about"][1])
    dz = np.median(collar[:, 2] - z_lr - tilt)
    assert abs(dz - co["z_offset"]) < 0.05 * case.meta["lr"]["spacing"]
    assert (signed_area_2d(hr.vertices, hr.faces) > 0).all()
    assert (signed_area_2d(lr.vertices, lr.faces) > 0).all()


# --- the bundled fixture (always present) -------------------------------------------------


def test_bundled_sample_is_present_small_and_attributed() -> None:
    folder = samples.bundled_sample_dir()
    names = {p.name for p in folder.iterdir()}
    assert {"hr.ply", "lr.ply", "borders.geojson", "README.md", "ATTRIBUTION"} <= names
    assert sum(p.stat().st_size for p in folder.iterdir()) < 2_000_000
    text = (folder / "README.md").read_text() + (folder / "ATTRIBUTION").read_text()
    for word in ("MIT", "lidar", "0.8.4", "dem.tif"):
        assert word in text
    assert "binary_little_endian" in (folder / "hr.ply").read_bytes()[:200].decode("ascii", "replace")


def test_bundled_sample_loads_georeferenced() -> None:
    case = samples.load_bundled_sample()
    assert case.crs == "EPSG:26915"
    assert 20_000 <= case.hr.n_vertices <= 40_000
    x, y = case.hr.vertices[:, 0], case.hr.vertices[:, 1]
    assert (4e5 < x).all() and (x < 5e5).all() and (5.1e6 < y).all() and (y < 5.2e6).all()
    assert case.hr.vertices.dtype == np.float64
    assert case.meta["hr"]["cell"] < 1.0  # finer than the 1 m DEM
    assert case.hr_object_face.sum() == case.meta["object"]["faces"]
    assert_borders_follow_hr(case)
    assert_overlap(case)
    # the pit is below the collar
    obj_v = np.unique(case.hr.faces[case.hr_object_face])
    assert case.hr.vertices[obj_v, 2].min() < case.hr.vertices[case.inner_loops[0], 2].min() - 2.0
    gj = json.loads((samples.bundled_sample_dir() / "borders.geojson").read_text())
    assert gj["crs"]["properties"]["name"] == "urn:ogc:def:crs:EPSG::26915"


def test_bundled_sample_rebuilds_bit_for_bit(tmp_path: Path) -> None:
    dem = require_shared(MINNESOTA)
    out = build_bundled_sample(tmp_path / "m", dem_path=dem)
    assert digest(out) == digest(samples.bundled_sample_dir()), (
        "the committed fixture differs from build_bundled_sample(); rebuild it and commit"
    )


# --- real-data cases ----------------------------------------------------------------------


def test_case_builds_reproducibly(tmp_path: Path) -> None:
    dem = require_shared(MINNESOTA)
    a = write_case(make_case(dem, hr_vertices_target=5000, object_shape="disc"), tmp_path / "a")
    b = write_case(make_case(dem, hr_vertices_target=5000, object_shape="disc"), tmp_path / "b")
    assert digest(a["hr"].parent) == digest(b["hr"].parent)
    c = write_case(make_case(dem, hr_vertices_target=5000, object_shape="disc", seed=1), tmp_path / "c")
    assert c["hr"].read_bytes() != a["hr"].read_bytes()  # the seed matters
    assert c["lr"].read_bytes() == a["lr"].read_bytes()  # LR is the DEM's own values


def test_write_and_load_case_round_trip(tmp_path: Path) -> None:
    dem = require_shared(MINNESOTA)
    case = make_case(dem, hr_vertices_target=3000, object_kind="block", object_shape="L", outer="inset")
    write_case(case, tmp_path)
    back = samples.load_case(tmp_path)
    assert (back.hr.vertices == case.hr.vertices).all() and (back.hr.faces == case.hr.faces).all()
    assert (back.lr.vertices == case.lr.vertices).all() and (back.lr.faces == case.lr.faces).all()
    assert (back.hr_object_face == case.hr_object_face).all()
    assert (back.outer_loop == case.outer_loop).all()
    assert back.crs == "EPSG:26915"


@pytest.mark.parametrize("target", [10_000, 100_000])
def test_case_sizes_for_benchmarks(target: int) -> None:
    dem = require_shared(MINNESOTA)
    case = make_case(dem, hr_vertices_target=target)
    assert abs(case.hr.n_vertices - target) / target < 0.02
    assert case.hr.n_faces == 2 * case.meta["hr"]["nx"] * case.meta["hr"]["ny"]
    assert_borders_follow_hr(case)
    assert_overlap(case)


@pytest.mark.parametrize("kind,shape", [("pit", "rect"), ("block", "L"), ("pit", "disc"), ("none", "rect")])
def test_object_kinds(kind: str, shape: str) -> None:
    dem = require_shared(MINNESOTA)
    case = make_case(dem, hr_vertices_target=4000, object_kind=kind, object_shape=shape)
    assert_borders_follow_hr(case)
    if kind == "none":
        assert not case.hr_object_face.any() and case.inner_loops == []
        return
    inner_v = np.unique(case.hr.faces[case.hr_object_face])
    off = np.setdiff1d(inner_v, case.inner_loops[0])
    ground = case.hr.vertices[case.inner_loops[0], 2]
    if kind == "pit":
        assert case.hr.vertices[off, 2].max() < ground.min()
    else:
        assert case.hr.vertices[off, 2].min() > ground.max()
    # concave L: its outline encloses less than its bounding box
    loop_xy = case.hr.vertices[case.inner_loops[0], :2]
    ext = loop_xy.max(0) - loop_xy.min(0)
    x, y = loop_xy[:, 0] - loop_xy[0, 0], loop_xy[:, 1] - loop_xy[0, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    if shape == "L":
        assert area < 0.8 * ext[0] * ext[1]
    elif shape == "rect":
        assert area == pytest.approx(ext[0] * ext[1])


def test_outer_modes() -> None:
    dem = require_shared(MINNESOTA)
    auto = make_case(dem, hr_vertices_target=2000, outer="auto")
    outer = [f for f in auto.borders["features"] if f["properties"]["role"] == "outer"][0]
    assert outer["geometry"] is None and outer["properties"]["auto"] is True
    inset = make_case(dem, hr_vertices_target=2000, outer="inset")
    loop = inset.outer_loop
    hr_edges = {tuple(sorted(e)) for e in np.concatenate([inset.hr.faces[:, [0, 1]], inset.hr.faces[:, [1, 2]], inset.hr.faces[:, [2, 0]]]).tolist()}
    assert all(tuple(sorted(e)) in hr_edges for e in zip(loop.tolist(), np.roll(loop, -1).tolist()))
    bnd = np.unique(boundary_edges(inset.hr.faces))
    assert not np.isin(loop, bnd).any()  # strictly inside the HR boundary


def test_small_coordinates_get_a_false_origin(tmp_path: Path) -> None:
    z = np.add.outer(np.linspace(0, 5, 80), np.linspace(0, 3, 90)) + 100.0
    path = tmp_path / "local.npz"
    np.savez(path, z=z, x0=0.5, y0=79.5, dx=1.0, dy=-1.0, crs="LOCAL", note="synthetic")
    case = make_case(path, hr_vertices_target=2000, collar_width=8.0, object_size=(6.0, 5.0), lr_spacing=3.0)
    assert case.meta["false_origin"] == [500000.0, 5000000.0]
    assert (case.hr.vertices[:, 0] > 5e5).all() and (case.lr.vertices[:, 1] > 5e6).all()


def test_sthelens_lr_skips_nan_cells() -> None:
    path = require_shared(STHELENS)
    dem = load_dem(path)
    case = make_case(path, hr_vertices_target=8000, object_kind="block", lr_spacing=60.0)
    lr = case.lr
    assert np.isfinite(lr.vertices).all()
    assert case.meta["lr"]["faces_dropped_nodata"] > 0
    r, c = np.nonzero(np.isnan(dem.z))
    x, y = dem.cell_xy(r, c)
    loc = PlanLocator(lr.vertices, lr.faces)
    assert (loc.find(np.c_[x, y]) < 0).all(), "an LR face spans a no-data cell"
    assert np.isfinite(case.hr.vertices).all()
    assert case.crs == "EPSG:26710"
    assert 5e5 < case.hr.vertices[:, 0].min() and 5.1e6 < case.hr.vertices[:, 1].min()
    assert_borders_follow_hr(case)
    assert_overlap(case)


def test_centre_on_nodata_is_refused() -> None:
    path = require_shared(STHELENS)
    dem = load_dem(path)
    r, c = np.argwhere(np.isnan(dem.z))[len(np.argwhere(np.isnan(dem.z))) // 2]
    x, y = dem.cell_xy(r, c)
    with pytest.raises(InputError, match="no data"):
        make_case(path, hr_vertices_target=2000, centre=(float(x), float(y)), collar_width=200.0,
                          object_size=(100.0, 100.0))


def test_loops_from_edges_refuses_pinched_boundary() -> None:
    # two triangles touching at one vertex
    edges = np.array([[0, 1], [1, 2], [2, 0], [2, 3], [3, 4], [4, 2]])
    with pytest.raises(BorderError):
        loops_from_edges(edges)


def test_faces_inside_loops_refuses_non_edges() -> None:
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    with pytest.raises(BorderError):
        samples.faces_inside_loops(faces, [np.array([0, 1, 3])])


def test_scan_case_puts_a_real_object_on_the_dem() -> None:
    scan = require_shared("scan_face000.ply")
    dem = require_shared(MINNESOTA)
    case = make_scan_case(scan, dem, hr_cell=0.3)
    assert case.meta["do_not_commit"] and "GPL-3" in case.meta["licence"]
    assert_borders_follow_hr(case)
    assert_overlap(case)
    assert (signed_area_2d(case.hr.vertices, case.hr.faces) > 0).all()  # 2.5D in plan
    # the scan's own holes are open edges of zone A, not of the collar
    loops = loops_from_edges(boundary_edges(case.hr.faces))
    assert len(loops) == 1 + case.meta["hr"]["scan_holes"] and case.meta["hr"]["scan_holes"] > 0
    obj_v = np.unique(case.hr.faces[case.hr_object_face])
    holes = [lp for lp in loops if not np.isin(lp, case.outer_loop).all()]
    assert all(np.isin(lp, obj_v).all() for lp in holes)
    # the object stands about object_width wide in plan, in UTM coordinates
    ext = np.ptp(case.hr.vertices[obj_v, :2], axis=0)
    assert ext[0] == pytest.approx(8.0, rel=1e-9) and (case.hr.vertices[:, 0] > 4e5).all()
    # nothing derived from the GPL scan sits in the package
    assert not any("scan" in p.name for p in samples.bundled_sample_dir().parent.rglob("*"))
