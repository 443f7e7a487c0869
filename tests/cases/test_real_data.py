"""Real data end to end: `collar run` on cases built from ../shared/data and on the bundled sample.

Every check of docs/design.md §5 must pass, with every ε_max strategy: zero cracks, zones A and B
unchanged, a height field, and triangles that grow from the object outward.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import plyfile
import pytest

from collar import samples
from collar.oneshot import one_shot
from collar_testing.cases import make_case, write_case
from collar_testing.scan import make_scan_case

STRATEGIES = [
    pytest.param(dict(eps_strategy="sigma-h", sigma_h=0.15), id="sigma-h"),
    pytest.param(dict(eps_strategy="lr-irregularity"), id="lr-irregularity"),
    pytest.param(dict(eps_strategy="curve"), id="curve"),
    pytest.param(dict(eps_strategy="value", eps_max=0.1, density_floor=True), id="value+density-floor"),
]


def _run(folder: Path, out: Path, dsn: str, srid: int, **params: object) -> dict:
    one_shot(hr_file=folder / "hr.ply", lr_file=folder / "lr.ply", borders_file=folder / "borders.geojson",
             out_dir=out, srid=srid, dsn=dsn, **params)  # type: ignore[arg-type]
    return json.loads((out / "report.json").read_text())


def _assert_good(report: dict, simplified: bool = True) -> None:
    failed = [(c["name"], c.get("value")) for c in report["checks"] if c["passed"] is False and c["kind"] == "invariant"]
    assert failed == [] and report["invariants_passed"]
    checks = {c["name"]: c for c in report["checks"]}
    # indicators may warn, each explained (the smallest angle with its cause)
    warned = {c["name"] for c in report["checks"] if c["passed"] is False}
    assert warned == {w["check"] for w in report["warnings"]} and all(w["explanation"] for w in report["warnings"])
    assert checks["seams_watertight"]["value"] == 0
    assert checks["zone_b_unchanged"]["passed"] and checks["zone_a_unchanged"]["passed"]
    # issue 8: outside the outer border the surface is the LR, to 1e-9 x (extent + height range)
    on_lr = checks["transition_on_lr"]
    assert on_lr["passed"] and on_lr["value"] <= on_lr["limit"] and on_lr["faces"] > 0
    assert checks["density_grows_outward"]["status"] == ("passed" if simplified else "not applicable")
    assert checks["eps_bound"]["status"] == ("passed" if simplified else "not applicable")
    assert report["min_angle"]["degrees"] > 0 and report["min_angle"]["cause"]


@pytest.mark.parametrize("params", STRATEGIES)
def test_bundled_sample_with_each_strategy(dsn: str, tmp_path: Path, params: dict) -> None:
    report = _run(samples.bundled_sample_dir(), tmp_path, dsn, 26915, **params)
    _assert_good(report)
    counts = report["counts"]
    assert counts["transition_faces"] < counts["transition_faces_unsimplified"]
    assert report["epsilon"]["strategy"] == (params["eps_strategy"] if params["eps_strategy"] != "value" else "value")
    assert report["epsilon"]["reason"]
    v = plyfile.PlyData.read(str(tmp_path / "transition.ply"))["vertex"]
    assert "eps" in v.data.dtype.names
    # eq. 5: eps is 0 on the inner border (d_n = 1) and eps_max at d_n = 0
    d_n, eps = np.asarray(v["d_n"]), np.asarray(v["eps"])
    assert np.allclose(eps[d_n == 1.0], 0.0) and np.allclose(eps[d_n == 0.0], report["epsilon"]["value"])


def test_bundled_sample_without_simplification(dsn: str, tmp_path: Path) -> None:
    report = _run(samples.bundled_sample_dir(), tmp_path, dsn, 26915, eps_strategy="none")
    _assert_good(report, simplified=False)
    assert report["counts"]["transition_faces"] == report["counts"]["transition_faces_unsimplified"]
    for name in ("transition.ply", "integrated.ply", "report.json", "view.png", "d_n.png", "density.png"):
        assert (tmp_path / name).exists(), name


def test_st_helens_dem_with_nodata(shared_data: Path, dsn: str, tmp_path: Path) -> None:
    """30 m USGS DEM with NaN cells: LR skips them, the collar sits on valid ground."""
    case = make_case(shared_data / "dem_sthelens_30m.npz", hr_vertices_target=15000, object_kind="block")
    folder = tmp_path / "case"
    write_case(case, folder)
    report = _run(folder, tmp_path / "out", dsn, 26710, eps_strategy="curve")
    _assert_good(report)


def test_real_range_scan_on_a_dem(shared_data: Path, dsn: str, tmp_path: Path) -> None:
    """The MeshLab range scan (irregular, with holes) as the object, set onto the Minnesota DEM."""
    case = make_scan_case(shared_data / "scan_face000.ply", shared_data / "dem_minnesota_1m.npz")
    folder = tmp_path / "case"
    write_case(case, folder)
    report = _run(folder, tmp_path / "out", dsn, 26915, eps_strategy="sigma-h", sigma_h=0.1)
    _assert_good(report)


def test_relief_scan_with_a_jagged_outer_border(shared_data: Path, dsn: str, tmp_path: Path) -> None:
    """Issue 8: the range scan's own jagged boundary as the outer border, LR vertices within the
    merge distance of its vertices (mm-rounded); unsimplified, then with the curve strategy."""
    from collar_testing.exact import make_relief_case

    folder = tmp_path / "case"
    write_case(make_relief_case(shared_data / "scan_face000.ply", window=(0.45, 1.0, 0.0, 0.5)), folder)
    report = _run(folder, tmp_path / "none", dsn, 0, eps_strategy="none")
    _assert_good(report, simplified=False)
    assert report["counts"]["triangulate_lr_kept_near_hr"] > 0  # the case does exercise the policy
    report = _run(folder, tmp_path / "sigma-h", dsn, 0, eps_strategy="sigma-h", sigma_h=0.01)
    _assert_good(report)


def test_autzen_lidar_tin(shared_data: Path, dsn: str, tmp_path: Path) -> None:
    """Issue 8: the Autzen LiDAR points as HR and (thinned) LR TINs, borders along HR edges."""
    from collar_testing.exact import make_cone_case

    folder = tmp_path / "case"
    write_case(make_cone_case(shared_data / "lidar_autzen.npz"), folder)
    report = _run(folder, tmp_path / "none", dsn, 0, eps_strategy="none")
    _assert_good(report, simplified=False)
    report = _run(folder, tmp_path / "sigma-h", dsn, 0, eps_strategy="sigma-h", sigma_h=0.3)
    _assert_good(report)
