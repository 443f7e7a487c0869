"""Automatic borders on synthetic objects with known footprints (collar.detect, no database)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely

from collar.borders import BorderLoops, zone_c_polygon
from collar.detect import DetectParams, detect_borders, footprint_borders
from collar.errors import BorderError
from collar.samples import faces_inside_loops
from collar_testing import objects


def _detect(case: objects.ObjectCase, **kw):
    return detect_borders(case.hr.vertices, case.hr.faces, case.lr.vertices, case.lr.faces, DetectParams(**kw))


def _check_kept(case: objects.ObjectCase, det) -> float:
    """Every true object face is inside an inner border (found topologically, as step 1 does);
    returns the share of terrain faces wrongly kept as object."""
    inside = faces_inside_loops(case.hr.faces, det.inner)
    assert (inside == det.object_face).all()
    missed = np.flatnonzero(case.object_face & ~inside)
    assert len(missed) == 0, f"{len(missed)} object faces would be blended"
    zone_c_polygon(BorderLoops(det.inner, det.outer), case.hr.vertices)  # a valid polygon with holes
    return float((inside & ~case.object_face).sum() / (~case.object_face).sum())


def test_building_with_vertical_walls_and_an_eave_over_the_collar():
    case = objects.building()
    det = _detect(case)
    assert len(det.inner) == 1
    share = _check_kept(case, det)
    t = det.thresholds
    assert t["faces_not_2_5d"] >= 96  # the 96 vertical wall faces at least
    # the loop runs at the wall foot plus one safety ring of 0.5 m: 7 x 7 m around the 6 x 6 m footprint
    assert det.objects[0]["plan_area"] == pytest.approx(7.0 ** 2 - 0.25, abs=0.3)
    assert share < 0.02
    # the eave (7.5 m square in plan) overhangs zone C: the border stays on the ground, it does not climb
    xy = case.hr.vertices[det.inner[0], :2]
    assert shapely.Polygon(xy).area < 7.5 ** 2


def test_excavation_pit_below_the_terrain():
    case = objects.pits([(10, 12, 22, 20)])
    det = _detect(case)
    assert len(det.inner) == 1
    share = _check_kept(case, det)
    assert share < 0.02
    t = det.thresholds
    # the co-registration offset (0.25 m) is removed by the plane, so the threshold stays near 5 σ
    assert t["co_registration_plane"]["dz0"] == pytest.approx(0.25, abs=0.03)
    assert 0.03 < t["dz_threshold"] < 0.2
    # the pit's plan area 12 x 8 m, plus the wall cells and the safety ring
    assert 96 < det.objects[0]["plan_area"] < 96 + 2 * (12 + 8) * 1.0 + 4


def test_two_objects_give_two_inner_borders():
    case = objects.pits([(6, 6, 14, 14), (20, 18, 32, 30)], name="two")
    det = _detect(case)
    assert len(det.inner) == 2
    _check_kept(case, det)
    assert sorted(round(o["plan_area"]) for o in det.objects) == [80, 168]


def test_objects_closer_than_the_gap_are_merged():
    # 0.5 m apart = one HR edge: closing by 2 rings bridges it, one inner border around both
    case = objects.pits([(6, 6, 14, 14), (14.5, 6, 22, 14)], name="close")
    det = _detect(case)
    assert len(det.inner) == 1
    _check_kept(case, det)
    det0 = _detect(case, close_edges=0, grow_edges=0)
    assert len(det0.inner) == 2


def test_scan_with_no_object_says_so():
    case = objects.no_object()
    with pytest.raises(BorderError, match=r"no object found: no HR face differs from the terrain \(thresholds: \|Δz\| > 0\.0"):
        _detect(case)


def test_sigma_h_sets_the_threshold():
    case = objects.pits([(10, 12, 22, 20)], depth=0.4)
    assert _detect(case).thresholds["dz_spread_source"] == "1.4826*MAD"
    det = _detect(case, sigma_h=0.05)
    assert det.thresholds["dz_threshold"] == pytest.approx(0.25)
    # a 0.4 m deep pit is found at 5 σ_H = 0.25 m; with σ_H = 0.1 m (threshold 0.5 m) only its steep walls remain
    with pytest.raises(BorderError, match="no object found"):
        _detect(case, sigma_h=0.1, slope_deg=80.0)


def test_object_reaching_the_hr_boundary_is_an_error():
    case = objects.pits([(-1, 10, 8, 20)], name="cut")
    with pytest.raises(BorderError, match=r"the object reaches the HR boundary \(\d+ object faces touch it"):
        _detect(case)


def test_ring_too_thin_is_an_error_with_the_numbers():
    case = objects.pits([(10, 12, 22, 20)])
    with pytest.raises(BorderError, match=r"the collar ring around object 0 is 8\.500 wide .* less than the minimum 10\.000"):
        _detect(case, min_ring=10.0)
    # a wider outer margin eats into the ring
    det = _detect(case, outer_margin=3.0)
    assert det.thresholds["ring_width"] == pytest.approx(8.5 + 1.0 - 3.0)


def test_specks_are_dropped_and_pinholes_filled():
    case = objects.pits([(10, 12, 22, 20)])
    v = case.hr.vertices.copy()
    lx, ly = v[:, 0] - objects.OFFSET[0], v[:, 1] - objects.OFFSET[1]
    speck = (np.abs(lx - 30) < 0.1) & (np.abs(ly - 30) < 0.1)  # one vertex 1 m up: a bush
    v[speck, 2] += 1.0
    hole = (np.abs(lx - 16) < 0.1) & (np.abs(ly - 16) < 0.1)  # one floor vertex back at ground level
    v[hole, 2] += 2.0
    case2 = replace(case, hr=type(case.hr)(v, case.hr.faces))
    det = _detect(case2)
    assert len(det.inner) == 1 and det.thresholds["specks_dropped"] >= 1
    _check_kept(case2, det)


def test_footprints_are_mapped_onto_hr_edges():
    case = objects.pits([(6, 6, 14, 14), (20, 18, 32, 30)], name="two")
    # footprints drawn 0.3 m too tight and off the HR vertices
    fps = [(f"gid={i}", np.asarray(shapely.Polygon(r).buffer(-0.3, join_style="mitre").exterior.coords))
           for i, r in enumerate(case.footprints)]
    det = footprint_borders(case.hr.vertices, case.hr.faces, case.lr.vertices, case.lr.faces, fps)
    assert len(det.inner) == 2 and [o["label"] for o in det.objects] == ["footprint gid=0", "footprint gid=1"]
    _check_kept(case, det)  # widened to the object pieces they cover
    # only one footprint: one inner border, the other pit is collar (and is reported by the run)
    det1 = footprint_borders(case.hr.vertices, case.hr.faces, case.lr.vertices, case.lr.faces, fps[1:])
    assert len(det1.inner) == 1
    far = [("gid=9", np.array([[0, 0], [1, 0], [1, 1]], float))]
    with pytest.raises(BorderError, match="footprint gid=9 covers no HR face"):
        footprint_borders(case.hr.vertices, case.hr.faces, case.lr.vertices, case.lr.faces, far)
    overlap = [fps[0], ("gid=7", np.asarray(shapely.Polygon(case.footprints[0]).buffer(1).exterior.coords))]
    with pytest.raises(BorderError, match="footprints gid=0 and gid=7 touch or overlap"):
        footprint_borders(case.hr.vertices, case.hr.faces, case.lr.vertices, case.lr.faces, overlap)


def test_outer_margin_zero_is_the_hr_boundary():
    from collar.borders import auto_outer_loop

    case = objects.pits([(10, 12, 22, 20)])
    det = _detect(case, outer_margin=0.0)
    boundary = auto_outer_loop(case.hr.faces, case.hr.vertices)
    assert sorted(det.outer.tolist()) == sorted(boundary.tolist())
    assert det.thresholds["ring_width"] == pytest.approx(10.0 - 0.5)  # pit wall at 10 m, one safety ring


def test_georeferenced_loops_are_hr_vertex_ids():
    """Loops are indices into the HR vertices, so the stored border geometry is the HR coordinates
    bit for bit (x ~ 500 000, y ~ 5 000 000)."""
    case = objects.pits([(10, 12, 22, 20)])
    det = _detect(case)
    for lp in det.inner + [det.outer]:
        assert lp.dtype == np.int64 and len(np.unique(lp)) == len(lp)
        assert shapely.LinearRing(case.hr.vertices[lp, :2]).is_simple
