"""Step 2 (triangulate.py) on synthetic cases: topology, exactness, precision."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import shapely

from collar.errors import CoverageError, InputError
from collar.mesh import ORIGIN_CROSSING, ORIGIN_HR, ORIGIN_LR, TriMesh, signed_area_2d
from collar.quality import transition_outside_deviation
from collar.tolerance import STRICT
from collar.triangulate import CollarInput, triangulate_transition
from collar_testing.synthetic import annulus_case, georef_annulus_case, two_inner_case, u_case

CASES = {
    "annulus": annulus_case,
    "u": u_case,
    "two_inner": two_inner_case,
    "georef": georef_annulus_case,
    # LR grid lines run exactly along the outer border, LR vertices sit on HR border vertices
    "u_aligned": lambda: u_case(lr_origin=(-5.0, -5.0)),
    # ... and the same a fraction of a millimetre off (merge / on-segment tolerance paths)
    "u_near": lambda: u_case(lr_origin=(-5.0 + 3e-4, -5.0 - 4e-4)),
}


@pytest.fixture(scope="module", params=list(CASES))
def case_mesh(request):
    case = CASES[request.param]()
    return case, triangulate_transition(case.inp)


def _edges(faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _local(case, mesh):
    return mesh.xyz[:, :2] - case.offset


def test_no_steiner_points(case_mesh):
    case, m = case_mesh
    inp = case.inp
    n_lr_kept = int((m.origin == ORIGIN_LR).sum())
    assert (m.origin == ORIGIN_HR).sum() == len(inp.hr_xyz)
    assert m.n_vertices == len(inp.hr_xyz) + n_lr_kept + m.stats["crossings"]
    # every vertex is used, crossings lie on the outer border
    assert (np.bincount(m.faces.ravel(), minlength=m.n_vertices) > 0).all()
    assert m.on_outer_border[m.origin == ORIGIN_CROSSING].all()


def test_faces_ccw_nondegenerate(case_mesh):
    case, m = case_mesh
    a = signed_area_2d(np.c_[_local(case, m), m.xyz[:, 2]], m.faces)
    assert (a > 1e-9).all()


def test_area_equals_region_r(case_mesh):
    case, m = case_mesh
    xy = _local(case, m)
    area = signed_area_2d(np.c_[xy, np.zeros(len(xy))], m.faces).sum()
    r = case.region_r()
    assert area == pytest.approx(r.area, rel=1e-9)
    union = shapely.coverage_union_all(shapely.polygons(xy[m.faces]))
    assert union.symmetric_difference(r).area < 1e-6 * r.area
    # zone C faces cover exactly zone C as realised: the outer chain (the border with the LR
    # vertices kept on it, at most tol.on_segment off it) minus the inner polygons
    zc = signed_area_2d(np.c_[xy, np.zeros(len(xy))], m.faces[m.face_in_zone_c]).sum()
    chain = shapely.Polygon(xy[m.outer_chain], [xy[lp] for lp in m.inner_loops])
    assert zc == pytest.approx(chain.area, rel=1e-9)
    assert chain.symmetric_difference(case.zone_c).area <= 1e-3 * shapely.Polygon(xy[m.outer_chain]).length


def test_border_edges_kept(case_mesh):
    case, m = case_mesh
    E = {tuple(e) for e in _edges(m.faces).tolist()}
    for lp in m.inner_loops:  # inner borders: HR edges, unsplit
        for a, b in zip(lp, np.roll(lp, -1)):
            assert (min(a, b), max(a, b)) in E
    ch = m.outer_chain  # outer border: HR edges, split only at crossings / LR vertices on it
    for a, b in zip(ch, np.roll(ch, -1)):
        assert (min(a, b), max(a, b)) in E
    hr_on = ch[m.origin[ch] == ORIGIN_HR]
    assert len(hr_on) == len(case.inp.outer_loop)
    np.testing.assert_array_equal(np.sort(hr_on), np.sort(case.inp.outer_loop))


def test_outside_outer_border_inside_one_lr_face(case_mesh):
    case, m = case_mesh
    xy = _local(case, m)
    out_f = m.faces[~m.face_in_zone_c]
    assert len(out_f)
    lr_xy = case.local(case.lr_xyz)
    # LR faces grown by the merge tolerance (an LR vertex <= tol.merge from an HR vertex is merged
    # into it, moving the LR face by that much); shrink each triangle a hair toward its centroid,
    # then it must lie in one LR face
    lr_polys = shapely.buffer(shapely.polygons(lr_xy[case.lr_faces]), 1e-3, join_style="mitre")
    tree = shapely.STRtree(lr_polys)
    cen = xy[out_f].mean(axis=1, keepdims=True)
    tri = shapely.polygons(cen + (xy[out_f] - cen) * (1 - 1e-7))
    ti, li = tree.query(tri, predicate="within")
    assert np.array_equal(np.unique(ti), np.arange(len(out_f)))
    # z_low of their vertices is the LR surface; LR/crossing vertices keep LR z as z
    v = np.unique(out_f.ravel())
    zlr = case.lr_z(m.xyz[v, :2])
    np.testing.assert_allclose(m.z_low[v], zlr, atol=1e-9)
    lr_like = v[m.origin[v] != ORIGIN_HR]
    np.testing.assert_allclose(m.xyz[lr_like, 2], m.z_low[lr_like], atol=0)
    # no vertex outside the outer polygon is in zone C
    # (an LR vertex kept on the border is in zone C, at most tol.on_segment off the polygon)
    p = case.outer_polygon
    outside = ~shapely.covers(p.buffer(1e-6), shapely.points(xy))
    assert not (m.in_zone_c & outside & ~m.on_outer_border).any()
    assert not (m.in_zone_c & ~shapely.covers(p.buffer(1e-3 + 1e-9), shapely.points(xy))).any()


def test_outside_outer_border_exactly_on_lr(case_mesh):
    """Issue 8: at every point of every face outside the outer border, the unblended surface
    is the LR surface to 1e-9 x (plan extent + height range), whatever was merged."""
    case, m = case_mesh
    lr = TriMesh(case.lr_xyz, case.lr_faces)
    r = transition_outside_deviation(np.c_[m.xyz[:, :2], m.z_low], m.faces, lr, m.xyz[m.outer_chain, :2])
    assert r["faces"] > 0 and r["uncovered"] == 0
    assert r["value"] <= r["limit"], r


def _rb_ids(case):
    f = case.inp.lr_faces
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return case.inp.lr_id[np.unique(u[c == 1])]


def test_r_boundary_too_close_to_outer_border():
    case = u_case(lr_origin=(-5.0 + 3e-4, -5.0 - 4e-4), import_buffer=0.0)
    with pytest.raises(CoverageError, match="boundary of the imported LR faces"):
        triangulate_transition(case.inp)


def test_euler_characteristic(case_mesh):
    case, m = case_mesh
    V, E, F = m.n_vertices, len(_edges(m.faces)), len(m.faces)
    assert V - E + F == 1 - len(case.inp.inner_loops)


def test_flags_and_heights(case_mesh):
    case, m = case_mesh
    hr = m.origin == ORIGIN_HR
    np.testing.assert_array_equal(m.z_high[hr], m.xyz[hr, 2])
    assert m.in_zone_c[hr].all()
    assert np.isnan(m.z_high[~m.in_zone_c]).all()
    assert np.isfinite(m.z_high[m.in_zone_c]).all()
    assert m.on_inner_border.sum() == sum(len(lp) for lp in case.inp.inner_loops)
    assert not (m.on_inner_border & m.on_outer_border).any()
    assert m.on_r_boundary.any() and not m.on_r_boundary[hr].any()  # the seam is LR-only
    assert m.on_r_boundary[m.origin == ORIGIN_LR].sum() == int(np.isin(m.source_id[m.origin == ORIGIN_LR], _rb_ids(case)).sum())
    assert (m.source_id[m.origin == ORIGIN_CROSSING] == -1).all()


def test_georef_bit_exact():
    case = georef_annulus_case()
    m = triangulate_transition(case.inp)
    assert case.inp.hr_xyz[:, 0].min() > 4_999_000
    n = len(case.inp.hr_xyz)
    assert np.array_equal(m.xyz[:n], case.inp.hr_xyz)  # bit for bit
    lr = m.origin == ORIGIN_LR
    rows = np.searchsorted(case.inp.lr_id, m.source_id[lr])
    assert np.array_equal(m.xyz[lr], case.inp.lr_xyz[rows])
    # the same topology as the un-shifted case (the local frame removes the offset)
    m0 = triangulate_transition(annulus_case().inp)
    assert m0.n_vertices == m.n_vertices and len(m0.faces) == len(m.faces)
    # crossings lie on their LR edge to well below a mm
    assert np.abs(m.xyz[:, :2] - case.offset - m0.xyz[:, :2]).max() < 1e-3


def test_lr_vertex_near_hr_vertex_is_merged():
    case = annulus_case()
    inp = case.inp
    # move an LR vertex inside zone C onto an HR vertex (0.2 mm off)
    inside = np.flatnonzero(np.isfinite(inp.lr_z_high))
    j = int(inside[0])
    lr_xyz = inp.lr_xyz.copy()
    k = int(np.argmin(np.hypot(*(inp.hr_xyz[:, :2] - lr_xyz[j, :2]).T)))
    lr_xyz[j, :2] = inp.hr_xyz[k, :2] + 2e-4
    inp2 = CollarInput(inp.hr_xyz, inp.hr_id, inp.hr_z_low, lr_xyz, inp.lr_id, inp.lr_z_high,
                       inp.lr_faces, inp.inner_loops, inp.outer_loop)
    m = triangulate_transition(inp2)
    assert m.stats["lr_merged"] == 1
    assert inp.lr_id[j] not in m.source_id[m.origin == ORIGIN_LR]


def test_lr_vertex_on_outer_border_splits_it():
    case = annulus_case()
    inp = case.inp
    # put an LR vertex (not on the boundary of R) exactly on the middle of an outer border edge
    lo = inp.outer_loop
    mids = 0.5 * (inp.hr_xyz[lo, :2] + inp.hr_xyz[np.roll(lo, -1), :2])
    cand = np.flatnonzero(~np.isin(inp.lr_id, _rb_ids(case)))
    d = np.hypot(*(inp.lr_xyz[cand, None, :2] - mids[None]).transpose(2, 0, 1))
    jj, k = np.unravel_index(np.argmin(d), d.shape)
    j, p = int(cand[jj]), mids[k]
    lr_xyz = inp.lr_xyz.copy()
    lr_xyz[j, :2] = p
    zh = inp.lr_z_high.copy()
    zh[j] = np.nan
    inp2 = CollarInput(inp.hr_xyz, inp.hr_id, inp.hr_z_low, lr_xyz, inp.lr_id, zh,
                       inp.lr_faces, inp.inner_loops, inp.outer_loop)
    m = triangulate_transition(inp2)
    assert m.stats["lr_on_outer_border"] == 1
    v = np.flatnonzero((m.origin == ORIGIN_LR) & (m.source_id == inp.lr_id[j]))
    assert len(v) == 1 and m.on_outer_border[v[0]] and m.in_zone_c[v[0]]
    assert np.isfinite(m.z_high[v[0]])


def test_coverage_errors():
    inp = annulus_case().inp
    zl = inp.hr_z_low.copy()
    zl[5] = np.nan
    with pytest.raises(CoverageError, match="no LR face under"):
        triangulate_transition(CollarInput(inp.hr_xyz, inp.hr_id, zl, inp.lr_xyz, inp.lr_id, inp.lr_z_high,
                                           inp.lr_faces, inp.inner_loops, inp.outer_loop))
    zh = inp.lr_z_high.copy()
    zh[np.isfinite(zh)] = np.nan
    with pytest.raises(CoverageError, match="no HR face above"):
        triangulate_transition(CollarInput(inp.hr_xyz, inp.hr_id, inp.hr_z_low, inp.lr_xyz, inp.lr_id, zh,
                                           inp.lr_faces, inp.inner_loops, inp.outer_loop))
    with pytest.raises(InputError):
        CollarInput(inp.hr_xyz, inp.hr_id[:-1], inp.hr_z_low, inp.lr_xyz, inp.lr_id, inp.lr_z_high,
                    inp.lr_faces, inp.inner_loops, inp.outer_loop)


def test_lr_vertex_exactly_on_hr_vertex_is_merged():
    case = annulus_case()
    inp = case.inp
    j = int(np.flatnonzero(np.isfinite(inp.lr_z_high))[0])
    lr_xyz = inp.lr_xyz.copy()
    k = int(np.argmin(np.hypot(*(inp.hr_xyz[:, :2] - lr_xyz[j, :2]).T)))
    lr_xyz[j, :2] = inp.hr_xyz[k, :2]
    inp2 = CollarInput(inp.hr_xyz, inp.hr_id, inp.hr_z_low, lr_xyz, inp.lr_id, inp.lr_z_high,
                       inp.lr_faces, inp.inner_loops, inp.outer_loop)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = triangulate_transition(inp2, STRICT)
    assert m.stats["lr_merged"] == 1 and m.stats["duplicates_left_out"] == 0
