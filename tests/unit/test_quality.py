"""Each quality check passes on the good toy model and FAILS on a deliberately broken one."""

from __future__ import annotations

import numpy as np
import pytest
from test_integrate import Toy, build_toy, do_integrate, spline

from collar import quality as q
from collar.locate import PlanLocator
from collar.mesh import (
    ORIGIN_CROSSING,
    ORIGIN_HR,
    ORIGIN_LR,
    TriMesh,
)


@pytest.fixture(scope="module")
def toy() -> Toy:
    return build_toy()


@pytest.fixture(scope="module")
def model(toy: Toy) -> TriMesh:
    return do_integrate(toy)


def copy_mesh(m: TriMesh) -> TriMesh:
    return TriMesh(m.vertices.copy(), m.faces.copy(), dict(m.vertex_data), {k: v.copy() for k, v in m.face_data.items()})


def transition_faces_of(m: TriMesh) -> np.ndarray:
    return np.flatnonzero(m.face_data["part"] == 1)


def interior_transition_face(toy: Toy) -> int:
    """A transition face with no vertex on a border (d_n strictly between 0 and 1)."""
    d = toy.d_n[toy.faces]
    return int(np.flatnonzero(((d > 0.3) & (d < 0.7)).all(1))[0])


# --- watertight ---------------------------------------------------------------------------


def test_good_model_is_watertight(toy: Toy, model: TriMesh) -> None:
    assert q.check_edges_manifold(model)["passed"]
    assert q.check_orientation(model)["passed"]
    r = q.check_seams(model, toy.lr, toy.lr_keep_face, toy.hr, toy.hr_object_face)
    assert r["passed"] and r["value"] == 0 and r["boundary_edges"] == 48  # LR outer boundary: 4 x 12


def test_crack_from_a_missing_face(toy: Toy, model: TriMesh) -> None:
    m = copy_mesh(model)
    drop = transition_faces_of(m)[5]
    m.faces = np.delete(m.faces, drop, axis=0)
    m.face_data = {k: np.delete(v, drop) for k, v in m.face_data.items()}
    r = q.check_seams(m, toy.lr, toy.lr_keep_face, toy.hr, toy.hr_object_face)
    assert not r["passed"] and r["value"] == 3


def test_crack_from_an_unshared_seam(toy: Toy) -> None:
    # declare the inner-border vertices crossings: coincident copies instead of shared vertices
    origin = toy.origin.copy()
    origin[np.isin(toy.source, toy.inner_loop) & (toy.origin == ORIGIN_HR)] = ORIGIN_CROSSING
    m = do_integrate(toy, origin=origin)
    r = q.check_seams(m, toy.lr, toy.lr_keep_face, toy.hr, toy.hr_object_face)
    assert not r["passed"] and r["value"] == len(toy.inner_loop)


def test_hr_open_edges_are_allowed(toy: Toy) -> None:
    # drop the object's faces of one cell: its open edges belong to the HR mesh itself
    hr_obj = toy.hr_object_face.copy()
    centroids = toy.hr.vertices[toy.hr.faces].mean(1)[:, :2] - [500000.0, 5000000.0]
    cell = int(np.argmin(np.linalg.norm(centroids, axis=1))) // 2  # cell in the middle of the pit
    hole = [2 * cell, 2 * cell + 1]
    assert hr_obj[hole].all()
    hr = TriMesh(toy.hr.vertices, np.delete(toy.hr.faces, hole, axis=0))
    obj = np.delete(hr_obj, hole)
    from collar.integrate import integrate

    m = integrate(toy.lr, toy.lr_keep_face, hr, obj, toy.xyz, toy.faces, toy.origin, toy.source)
    r = q.check_seams(m, toy.lr, toy.lr_keep_face, hr, obj)
    assert r["passed"], r
    assert r["boundary_edges"] == 48 + 4


def test_flipped_face_is_inconsistent(toy: Toy, model: TriMesh) -> None:
    m = copy_mesh(model)
    k = transition_faces_of(m)[interior_transition_face(toy)]
    m.faces[k] = m.faces[k, ::-1]
    assert not q.check_orientation(m)["passed"]
    f = toy.faces.copy()
    k = interior_transition_face(toy)
    f[k] = f[k, ::-1]
    r = q.check_ccw(toy.xyz, f)
    assert not r["passed"] and r["value"] == 1


def test_non_manifold_edge(model: TriMesh) -> None:
    m = copy_mesh(model)
    a, b, _ = m.faces[transition_faces_of(m)[10]]
    extra = np.array([[b, a, 0]])  # a third face on edge (a, b)
    m.faces = np.concatenate([m.faces, extra])
    r = q.check_edges_manifold(m)
    assert not r["passed"] and r["max_faces_per_edge"] == 3


# --- zones unchanged ----------------------------------------------------------------------


def test_zones_unchanged_on_good_model(toy: Toy, model: TriMesh) -> None:
    assert q.check_zone_b_unchanged(model, toy.lr, toy.lr_keep_face)["passed"]
    assert q.check_zone_a_unchanged(model, toy.hr, toy.hr_object_face)["passed"]


def test_moved_zone_b_vertex(toy: Toy, model: TriMesh) -> None:
    m = copy_mesh(model)
    k = m.faces[0, 0]  # first face is zone B
    m.vertices[k, 2] = np.nextafter(m.vertices[k, 2], np.inf)  # one ulp
    r = q.check_zone_b_unchanged(m, toy.lr, toy.lr_keep_face)
    assert not r["passed"] and r["value"] >= 1
    assert q.check_zone_a_unchanged(m, toy.hr, toy.hr_object_face)["passed"]


def test_moved_zone_a_vertex_and_reordered_face(toy: Toy, model: TriMesh) -> None:
    m = copy_mesh(model)
    k = m.faces[-1, 0]  # last face is zone A
    m.vertices[k, 0] += 1e-9
    assert not q.check_zone_a_unchanged(m, toy.hr, toy.hr_object_face)["passed"]
    m = copy_mesh(model)
    m.faces[-1] = np.roll(m.faces[-1], 1)  # same triangle, other first corner: not bit for bit
    assert not q.check_zone_a_unchanged(m, toy.hr, toy.hr_object_face)["passed"]


def test_missing_zone_b_face(toy: Toy, model: TriMesh) -> None:
    m = copy_mesh(model)
    m.faces = m.faces[1:]
    m.face_data = {k: v[1:] for k, v in m.face_data.items()}
    assert not q.check_zone_b_unchanged(m, toy.lr, toy.lr_keep_face)["passed"]


# --- on LR outside the outer border -------------------------------------------------------


def test_transition_off_lr_outside_outer_border(toy: Toy) -> None:
    ok = q.check_transition_on_lr(toy.xyz, toy.faces, toy.lr, toy.outer_xy)
    assert ok["passed"] and ok["value"] < 1e-9
    xyz = toy.xyz.copy()
    k = int(np.flatnonzero(toy.origin == ORIGIN_CROSSING)[0])  # a crossing on the outer border
    xyz[k, 2] += 0.01
    r = q.check_transition_on_lr(xyz, toy.faces, toy.lr, toy.outer_xy)
    assert not r["passed"] and r["value"] == pytest.approx(0.01, rel=1e-6)


def test_transition_outside_lr_coverage_fails(toy: Toy) -> None:
    xyz = toy.xyz.copy()
    k = int(np.flatnonzero(toy.origin == ORIGIN_LR)[0])
    xyz[k, 0] += 1e4  # far outside the LR model
    r = q.check_transition_on_lr(xyz, toy.faces, toy.lr, toy.outer_xy)
    assert not r["passed"] and r["uncovered"] >= 1


# --- height field -------------------------------------------------------------------------


def test_overlap_is_detected(toy: Toy) -> None:
    assert q.check_no_overlap(toy.xyz, toy.faces)["passed"]
    # a CCW face laid over others: all faces CCW, but plan area counted twice there
    f = np.concatenate([toy.faces, toy.faces[[interior_transition_face(toy)]][:, [1, 2, 0]]])
    assert q.check_ccw(toy.xyz, f)["passed"]
    r = q.check_no_overlap(toy.xyz, f)
    assert not r["passed"] and r["value"] > 1e-6


def test_fold_over_by_a_moved_vertex(toy: Toy) -> None:
    # move an interior vertex across its neighbours: some faces turn clockwise and overlap
    xyz = toy.xyz.copy()
    k = toy.faces[interior_transition_face(toy), 0]
    xyz[k, 0] += 3.0
    assert not q.check_ccw(xyz, toy.faces)["passed"]
    assert not q.check_no_overlap(xyz, toy.faces)["passed"]


def test_sliver_is_detected(toy: Toy) -> None:
    assert q.check_slivers(toy.xyz, toy.faces)["passed"]
    xyz = np.array([[0, 0, 0], [10, 0, 0], [5, 1e-4, 0], [5, 5, 0]], float) + [500000.0, 5000000.0, 0]
    f = np.array([[0, 1, 2], [0, 2, 3]])
    r = q.check_slivers(xyz, f)
    assert not r["passed"] and r["below"] == 1 and r["value"] < 0.01


def test_euler_characteristic(toy: Toy) -> None:
    assert q.check_euler(toy.faces, 1)["passed"]
    assert not q.check_euler(toy.faces, 0)["passed"]
    f = np.delete(toy.faces, interior_transition_face(toy), axis=0)  # a hole: one more boundary loop
    r = q.check_euler(f, 1)
    assert not r["passed"] and r["value"] == -1


# --- blend near the borders, density ------------------------------------------------------


def _z_low(toy: Toy) -> np.ndarray:
    return PlanLocator(toy.lr.vertices, toy.lr.faces).z(toy.xyz[:, :2])


def _z_high(toy: Toy) -> np.ndarray:
    return PlanLocator(toy.hr.vertices, toy.hr.faces[~toy.hr_object_face]).z(toy.xyz[:, :2])


def test_follows_hr_fails_when_lr_is_kept(toy: Toy) -> None:
    good = q.check_follows_hr(toy.xyz, toy.d_n, toy.hr, toy.hr_object_face, toy.lr)
    assert good["passed"]
    xyz = toy.xyz.copy()
    xyz[:, 2] = _z_low(toy)  # lambda = 0 everywhere: LR everywhere
    r = q.check_follows_hr(xyz, toy.d_n, toy.hr, toy.hr_object_face, toy.lr)
    assert not r["passed"] and r["value"] > 0.9


def test_slope_follows_hr_fails_when_lr_is_kept(toy: Toy) -> None:
    good = q.check_slope_follows_hr(toy.xyz, toy.faces, toy.d_n, toy.hr, toy.hr_object_face)
    assert good["passed"]
    xyz = toy.xyz.copy()
    near = toy.d_n < 1.0
    xyz[near, 2] = _z_low(toy)[near]  # inner border kept, the rest LR: a step in slope
    r = q.check_slope_follows_hr(xyz, toy.faces, toy.d_n, toy.hr, toy.hr_object_face)
    assert not r["passed"] and r["value"] > 5.0


def test_follows_lr_fails_when_hr_is_kept(toy: Toy) -> None:
    assert q.check_follows_lr(toy.xyz, toy.d_n, toy.hr, toy.hr_object_face, toy.lr)["passed"]
    xyz = toy.xyz.copy()
    zh = _z_high(toy)
    over = np.isfinite(zh)
    xyz[over, 2] = zh[over]
    r = q.check_follows_lr(xyz, toy.d_n, toy.hr, toy.hr_object_face, toy.lr)
    assert not r["passed"] and r["value"] > 0.9


def test_linear_lambda_still_passes(toy: Toy) -> None:
    zl, zh = _z_low(toy), _z_high(toy)
    xyz = toy.xyz.copy()
    inside = (toy.d_n > 0) & (toy.d_n < 1)
    xyz[inside, 2] = zl[inside] + toy.d_n[inside] * (zh[inside] - zl[inside])
    assert q.check_follows_hr(xyz, toy.d_n, toy.hr, toy.hr_object_face, toy.lr)["passed"]
    assert q.check_follows_lr(xyz, toy.d_n, toy.hr, toy.hr_object_face, toy.lr)["passed"]
    assert spline(np.array([0.9]))[0] == pytest.approx(0.98)


def graded_annulus(r_in: float = 5.0, r_out: float = 30.0,
                   dense_outer: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A simplified-looking collar: rings whose spacing grows outward; d_n from the radius.
    ``dense_outer``: the outer border ring keeps the HR spacing (0.5), as a frozen outer border
    does after step 4."""
    import triangle

    radii, r, step = [], r_in, 0.5
    while r < r_out:
        radii.append(r)
        r, step = r + step, step * 1.35
    radii.append(r_out)
    pts = []
    for rad in radii:
        k = max(8, int(2 * np.pi * rad / (0.5 * (rad - r_in) + 0.5)))
        if dense_outer and rad == r_out:
            k = int(2 * np.pi * rad / 0.5)
        t = np.linspace(0, 2 * np.pi, k, endpoint=False)
        pts.append(np.c_[rad * np.cos(t), rad * np.sin(t)])
    pts = np.concatenate(pts)
    n_in = len(pts[: max(8, int(2 * np.pi * r_in / 0.5))])
    segs = np.c_[np.arange(n_in), (np.arange(n_in) + 1) % n_in]
    tri = triangle.triangulate({"vertices": pts, "segments": segs, "holes": [[0.0, 0.0]]}, "pcQ")
    assert len(tri["vertices"]) == len(pts)
    rad = np.linalg.norm(pts, axis=1)
    d_n = np.clip((r_out - rad) / (r_out - r_in), 0.0, 1.0)
    d_n[np.abs(rad - r_out) < 1e-9] = 0.0  # on the outer border: exactly 0, as blend gives it
    xyz = np.c_[pts + [600000.0, 5500000.0], np.zeros(len(pts))]
    return xyz, tri["triangles"].astype(np.int64), d_n


def test_density_grows_outward_and_fails_when_reversed(toy: Toy) -> None:
    xyz, f, d_n = graded_annulus()
    good = q.check_density(xyz, f, d_n)
    assert good["passed"], good
    bad = q.check_density(xyz, f, 1.0 - d_n)
    assert not bad["passed"] and bad["tau"] < 0
    assert len(bad["value"]) == 10
    # uniform triangles (the unsimplified toy): no growth
    assert not q.check_density(toy.xyz, toy.faces, toy.d_n)["passed"]


def test_density_check_leaves_out_the_frozen_outer_ring_not_an_inversion() -> None:
    """Issue 14 freezes the outer border's HR vertices: the band along it keeps the HR size of
    the input. The check judges the grading without that band; sizes shrinking outward still
    fail it."""
    xyz, f, d_n = graded_annulus(dense_outer=True)
    assert (d_n == 0).sum() > 300  # the HR-dense ring on the outer border
    good = q.check_density(xyz, f, d_n)
    assert good["passed"], good
    others = [v for v in good["value"][1:] if v is not None]
    assert good["value"][0] < 0.1 * max(others)  # the band along the ring: HR-sized faces
    bad = q.check_density(xyz, f, 1.0 - d_n)  # sizes shrinking outward, dense ring inside
    assert not bad["passed"] and bad["tau"] < 0
