"""``collar run --borders auto`` end to end: synthetic objects with known footprints, the bundled
sample, and real data from ../shared/data. Every true object face must end up inside an inner
border (zone A: never blended); the share of terrain faces wrongly kept as object is measured."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import psycopg
import pytest
import shapely

from collar.detect import DetectParams, detect_borders
from collar.oneshot import AutoBorders, one_shot
from collar.ply import write_ply
from collar.samples import Case, bundled_sample_dir, load_bundled_sample
from collar_testing import objects
from collar_testing.cases import make_case
from collar_testing.scan import make_scan_case

SRID = 25832


def _kept_share(object_face: np.ndarray, zone_a: np.ndarray) -> tuple[int, float]:
    """(true object faces blended, share of terrain faces kept as object)."""
    kept = np.zeros(len(object_face), bool)
    kept[zone_a] = True
    return int((object_face & ~kept).sum()), float((kept & ~object_face).sum() / (~object_face).sum())


def _run_auto(tmp_path: Path, dsn: str, hr, lr, srid: int, **kw) -> tuple[int, dict]:
    write_ply(tmp_path / "hr.ply", hr)
    write_ply(tmp_path / "lr.ply", lr)
    summary = one_shot(hr_file=tmp_path / "hr.ply", lr_file=tmp_path / "lr.ply", borders_file=AutoBorders(DetectParams(**kw)),
                       out_dir=tmp_path / "out", srid=srid, eps_strategy="curve", dsn=dsn)
    run_id = int(re.match(r"run (\d+):", summary).group(1))  # type: ignore[union-attr]
    return run_id, json.loads((tmp_path / "out" / "report.json").read_text())


def _zone_a(dsn: str, run_id: int) -> np.ndarray:
    with psycopg.connect(dsn) as conn:
        rows = conn.execute("SELECT face_id FROM model.run_hr_faces WHERE run_id = %s AND zone = 'A'", (run_id,)).fetchall()
    return np.array([r[0] for r in rows], np.int64)


@pytest.mark.parametrize("make", [
    pytest.param(lambda: objects.building(), id="building-walls-eave"),
    pytest.param(lambda: objects.pits([(10, 12, 22, 20)]), id="pit"),
    pytest.param(lambda: objects.pits([(6, 6, 14, 14), (20, 18, 32, 30)], name="two"), id="two-objects"),
])
def test_run_with_automatic_borders_on_synthetic_objects(make, tmp_path: Path, dsn: str) -> None:
    case = make()
    run_id, report = _run_auto(tmp_path, dsn, case.hr, case.lr, SRID)
    # None: not applicable (e.g. follows_lr_near_outer when step 4 left no vertex in its band)
    assert [c["name"] for c in report["checks"] if c["passed"] is False] == []
    blended, share = _kept_share(case.object_face, _zone_a(dsn, run_id))
    assert blended == 0, f"{blended} object faces blended"
    assert share < 0.03, f"{share:.2%} of the terrain faces kept as object"


def test_run_with_automatic_borders_on_the_bundled_sample(tmp_path: Path, dsn: str) -> None:
    case = load_bundled_sample()
    folder = bundled_sample_dir()
    summary = one_shot(hr_file=folder / "hr.ply", lr_file=folder / "lr.ply", borders_file=AutoBorders(DetectParams()),
                       out_dir=tmp_path, srid=26915, eps_strategy="curve", dsn=dsn)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["inputs"]["borders"] == "auto"
    # None: not applicable (e.g. follows_lr_near_outer when step 4 left no vertex in its band)
    assert [c["name"] for c in report["checks"] if c["passed"] is False] == []
    run_id = int(summary.split(":")[0].split()[1])
    blended, share = _kept_share(case.hr_object_face, _zone_a(dsn, run_id))
    assert blended == 0
    # measured: 412 of 45 720 terrain faces (0.90 %), the one safety ring around the pit
    assert share < 0.015
    with psycopg.connect(dsn) as conn:
        area = conn.execute("SELECT params->'detected_objects'->0->>'plan_area' FROM hr_model.borders "
                            "WHERE border_set = 'auto' AND role = 'inner'").fetchone()[0]
    true = sum(shapely.Polygon(case.hr.vertices[lp, :2]).area for lp in case.inner_loops)
    assert true < float(area) < 1.15 * true  # measured 153.9 m² against 139.2 m²


def _detect_share(case: Case, **kw) -> tuple[int, float, float, float]:
    det = detect_borders(case.hr.vertices, case.hr.faces, case.lr.vertices, case.lr.faces, DetectParams(**kw))
    xy = case.hr.vertices[:, :2]
    true = sum(shapely.Polygon(xy[lp]).area for lp in case.inner_loops)
    blended, share = _kept_share(case.hr_object_face, np.flatnonzero(det.object_face))
    return blended, share, sum(o["plan_area"] for o in det.objects), true


def test_real_range_scan_detected_on_a_dem(shared_data: Path) -> None:
    """scan_face000.ply (a real range scan, 86 k vertices) set onto the Minnesota DEM: the scan's
    fine faces and holes stay inside the inner border."""
    case = make_scan_case(shared_data / "scan_face000.ply", shared_data / "dem_minnesota_1m.npz")
    blended, share, area, true = _detect_share(case)
    assert blended == 0
    # measured: 3 383 of 41 384 collar faces (8.2 %); 83.5 m² detected against 68.6 m²
    assert share < 0.10 and true < area < 1.3 * true


def test_real_dem_block_detected(shared_data: Path) -> None:
    case = make_case(shared_data / "dem_minnesota_1m.npz", object_kind="block", object_shape="L")
    blended, share, area, true = _detect_share(case)
    assert blended == 0
    # measured: 408 of 35 880 terrain faces (1.1 %); 232.7 m² against 210.0 m²
    assert share < 0.02 and true < area < 1.15 * true


def test_steep_coarse_dem_needs_sigma_h(shared_data: Path) -> None:
    """St Helens 30 m: bicubic HR ground departs from the linear LR TIN by metres on the flanks,
    so the robust spread (0.54 m) is too small there; σ_H = 2 m sets the threshold to 10 m."""
    from collar.errors import BorderError

    case = make_case(shared_data / "dem_sthelens_30m.npz", object_kind="pit")
    with pytest.raises(BorderError, match="the object reaches the HR boundary"):
        _detect_share(case)
    blended, share, area, true = _detect_share(case, sigma_h=2.0)
    assert blended == 0
    # measured: 408 of 34 560 terrain faces (1.2 %); 272 400 m² against 252 000 m²
    assert share < 0.02 and true < area < 1.15 * true
