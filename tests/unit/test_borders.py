"""borders.py: GeoJSON reading, snapping onto HR edges, auto outer loop, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from collar.borders import (
    BorderLoops,
    DrawnBorder,
    auto_outer_loop,
    loop_polygon,
    read_geojson,
    snap_borders,
    zone_c_polygon,
)
from collar.errors import BorderError
from collar_testing.synthetic import annulus_case, two_inner_case, u_case


def _fc(*features, **top):
    return {"type": "FeatureCollection", "features": list(features), **top}


def _feat(role, gtype, coords, **props):
    p = {"role": role, **props} if role is not None else props
    return {"type": "Feature", "properties": p, "geometry": {"type": gtype, "coordinates": coords}}


SQ = [[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]


@pytest.fixture(scope="module")
def ann():
    return annulus_case(h=0.4)


def _ring_idx(case, k):
    """Indices (full HR mesh) of the k-th border ring: outer = 0, inner = 1..."""
    xy = case.hr_xyz[:, :2]
    ring = case.outer_xy if k == 0 else case.inner_xy[k - 1]
    d = np.hypot(*(xy[None, :, :] - ring[:, None, :]).transpose(2, 0, 1))
    return d.argmin(axis=1)


def _same_loop(a, b):
    a, b = list(a), list(b)
    if len(a) != len(b) or set(a) != set(b):
        return False
    i = a.index(b[0])
    return a[i:] + a[:i] == b


# ---------------------------------------------------------------------------------------
# read_geojson
# ---------------------------------------------------------------------------------------
def test_read_geojson_roles_and_geometries(tmp_path):
    fc = _fc(_feat("inner", "LineString", [[0, 0, 5], [1, 0, 5], [1, 1, 5], [0, 0, 5]]),
             _feat("inner", "Polygon", [SQ]), _feat("outer", "Polygon", [[[-5, -5], [5, -5], [5, 5], [-5, 5], [-5, -5]]]))
    p = tmp_path / "b.geojson"
    p.write_text(json.dumps(fc))
    for src in (p, str(p), json.dumps(fc), fc):
        b = read_geojson(src)
        assert [d.role for d in b] == ["inner", "inner", "outer"]
        assert b[0].coords.shape == (4, 3) and not b[2].auto


def test_read_geojson_auto_outer():
    inner = _feat("inner", "Polygon", [SQ])
    for fc in (_fc(inner), _fc(inner, outer="auto"),
               _fc(inner, {"type": "Feature", "properties": {"role": "outer"}, "geometry": None}),
               _fc(inner, _feat("outer", "Polygon", [SQ], auto=True))):
        b = read_geojson(fc)
        assert b[-1].role == "outer" and b[-1].auto


@pytest.mark.parametrize("src, msg", [
    ("{not json", "not GeoJSON"),
    ({"type": "Feature"}, "not a GeoJSON FeatureCollection"),
    (_fc(_feat(None, "Polygon", [SQ])), "no valid 'role'"),
    (_fc(_feat("middle", "Polygon", [SQ])), "no valid 'role'"),
    (_fc(_feat("inner", "Polygon", [SQ]), _feat("outer", "Polygon", [SQ]), _feat("outer", "Polygon", [SQ])), "2 outer"),
    (_fc(_feat("outer", "Polygon", [SQ])), "no inner border"),
    (_fc(_feat("inner", "Point", [0, 0])), "unsupported geometry type 'Point'"),
    (_fc(_feat("inner", "GeometryCollection", [SQ])), "unsupported geometry type"),
    (_fc(_feat("inner", "LineString", [[0, 0], [1, 0], [1, 1]])), "not closed"),
])
def test_read_geojson_errors(src, msg):
    with pytest.raises(BorderError, match=msg):
        read_geojson(src)


def test_read_geojson_missing_file(tmp_path):
    with pytest.raises(BorderError, match="cannot read"):
        read_geojson(tmp_path / "nope.geojson")


# ---------------------------------------------------------------------------------------
# snapping
# ---------------------------------------------------------------------------------------
def test_snap_fills_paths_and_orients_ccw(ann):
    xy = ann.hr_xyz[:, :2]
    inner_idx = _ring_idx(ann, 1)
    rng = np.random.default_rng(3)
    sparse = xy[inner_idx[::3]][::-1]  # every 3rd vertex, clockwise, with 1 cm noise
    drawn = sparse + rng.uniform(-0.01, 0.01, sparse.shape)
    loops = snap_borders([DrawnBorder("inner", np.vstack([drawn, drawn[:1]]), "test")], ann.hr_xyz, ann.hr_faces)
    assert isinstance(loops, BorderLoops)
    assert _same_loop(loops.inner[0], inner_idx)  # filled in along the ring, CCW
    assert _same_loop(loops.outer, _ring_idx(ann, 0))  # auto
    zc = zone_c_polygon(loops, ann.hr_xyz)
    assert zc.area == pytest.approx(ann.zone_c.area)
    assert loop_polygon(loops.outer, ann.hr_xyz).exterior.is_ccw


def test_snap_too_far(ann):
    ring = ann.inner_xy[0][::4].copy()
    ring[2] += 0.2
    with pytest.raises(BorderError, match=r"vertex 2 .* from the nearest HR vertex"):
        snap_borders([DrawnBorder("inner", ring, "t")], ann.hr_xyz, ann.hr_faces)


def test_snap_leaves_hr_edges():
    u = u_case()
    xy = u.hr_xyz[:, :2]
    want = np.array([[0, 0], [10, 0], [10, 10], [7, 10], [7, 8], [3, 8], [3, 10], [0, 10]], float)
    idx = np.hypot(*(xy[None] - want[:, None]).transpose(2, 0, 1)).argmin(axis=1)
    inner = DrawnBorder("inner", u.inner_xy[0], "t")
    with pytest.raises(BorderError, match="leaves the HR edges between its vertex 4"):
        snap_borders([inner, DrawnBorder("outer", xy[idx], "t")], u.hr_xyz, u.hr_faces)


def test_snap_self_intersecting(ann):
    xy = ann.hr_xyz[:, :2]
    want = np.array([[6, 1], [8.5, 3.5], [8.5, 1], [6, 3.5]])
    idx = np.hypot(*(xy[None] - want[:, None]).transpose(2, 0, 1)).argmin(axis=1)
    with pytest.raises(BorderError, match="self-intersecting"):
        snap_borders([DrawnBorder("inner", xy[idx], "t")], ann.hr_xyz, ann.hr_faces)


def test_snap_fewer_than_three(ann):
    p = ann.inner_xy[0][0]
    drawn = np.array([p, p + 0.01, p + [0.0, 0.02]])
    with pytest.raises(BorderError, match="fewer than 3"):
        snap_borders([DrawnBorder("inner", drawn, "t")], ann.hr_xyz, ann.hr_faces)


def test_inner_not_inside_outer(ann):
    xy = ann.hr_xyz[:, :2]
    r = np.hypot(*xy.T)
    # outer drawn around the object only (r ~ 3): the inner border (r = 5) is outside it
    want = np.column_stack([3 * np.cos(np.linspace(0, 2 * np.pi, 10, endpoint=False)),
                            3 * np.sin(np.linspace(0, 2 * np.pi, 10, endpoint=False))])
    idx = np.hypot(*(xy[None] - want[:, None]).transpose(2, 0, 1)).argmin(axis=1)
    assert (r[idx] < 4).all()
    with pytest.raises(BorderError, match="not inside the outer border"):
        snap_borders([DrawnBorder("inner", ann.inner_xy[0], "t"), DrawnBorder("outer", xy[idx], "o")],
                     ann.hr_xyz, ann.hr_faces)


def test_inner_loops_touching():
    c = two_inner_case()
    a = DrawnBorder("inner", c.inner_xy[0], "a")
    with pytest.raises(BorderError, match="touch or overlap"):
        snap_borders([a, DrawnBorder("inner", c.inner_xy[0][::-1], "b")], c.hr_xyz, c.hr_faces)
    ok = snap_borders([a, DrawnBorder("inner", c.inner_xy[1], "b")], c.hr_xyz, c.hr_faces)
    assert len(ok.inner) == 2


# ---------------------------------------------------------------------------------------
# auto outer loop
# ---------------------------------------------------------------------------------------
def test_auto_outer_loop_with_holes(ann):
    faces = ann.hr_faces
    xy = ann.hr_xyz[:, :2]
    cen = xy[faces].mean(axis=1)
    holed = faces[np.hypot(*(cen - [7.5, 0]).T) > 0.9]  # punch a hole into the collar
    loop = auto_outer_loop(holed, ann.hr_xyz)
    assert _same_loop(loop, _ring_idx(ann, 0))


def test_auto_outer_loop_errors():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])  # two triangles sharing one vertex
    with pytest.raises(BorderError, match="not manifold"):
        auto_outer_loop(bowtie, v)
    tet = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    with pytest.raises(BorderError, match="no boundary"):
        auto_outer_loop(tet, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float))
