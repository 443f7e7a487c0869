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
def test_run_checks_reports_failures_and_skips(toy: Toy, model: TriMesh) -> None:
    m = copy_mesh(model)
    k = m.faces[0, 0]
    m.vertices[k, 2] += 1.0
    res = q.run_checks(m, lr=toy.lr, lr_keep_face=toy.lr_keep_face, hr=toy.hr, hr_object_face=toy.hr_object_face,
                       transition_xyz=toy.xyz, transition_faces=toy.faces, n_inner_borders=1)
    by = {r["name"]: r for r in res}
    assert by["zone_b_unchanged"]["passed"] is False
    assert by["transition_on_lr"]["passed"] is None and "outer" in by["transition_on_lr"]["note"]
    assert by["density_grows_outward"]["passed"] is None
    assert all({"name", "passed", "value", "limit"} <= set(r) for r in res)


def test_surface_checks_run_ahead_give_what_run_checks_gives(toy: Toy, model: TriMesh) -> None:
    """The worker runs the surface-only checks while it reads the models: passed in as
    ``surface``, the report is the one run_checks makes itself, in the same order; a broken
    surface still fails them."""
    kw = dict(lr=toy.lr, lr_keep_face=toy.lr_keep_face, hr=toy.hr, hr_object_face=toy.hr_object_face,
              transition_faces=toy.faces, n_inner_borders=1)
    whole = q.run_checks(model, transition_xyz=toy.xyz, **kw)
    ahead = q.surface_checks(toy.xyz, toy.faces, n_inner_borders=1)
    assert q.run_checks(model, transition_xyz=toy.xyz, surface=ahead, **kw) == whole
    folded = toy.faces.copy()
    folded[0] = folded[0, ::-1]  # one face flipped in plan
    bad = {r["name"]: r for r in q.surface_checks(toy.xyz, folded, n_inner_borders=1)}
    assert bad["height_field_ccw"]["passed"] is False


def test_plan_locator_is_exact_on_a_plane() -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 100, (200, 2)) + [700000.0, 5800000.0]
    import triangle

    t = triangle.triangulate({"vertices": xy - xy.mean(0)}, "Q")
    z = 3.0 + 0.1 * (xy[:, 0] - 700000.0) - 0.2 * (xy[:, 1] - 5800000.0)
    loc = PlanLocator(np.c_[xy, z], t["triangles"])
    p = xy[:50] * 0.5 + xy[50:100] * 0.5
    want = 3.0 + 0.1 * (p[:, 0] - 700000.0) - 0.2 * (p[:, 1] - 5800000.0)
    assert np.allclose(loc.z(p), want, atol=1e-8)
    assert np.isnan(loc.z(np.array([[0.0, 0.0]])))[0]


def test_plan_locator_edges_vertices_degenerate_faces_and_nan() -> None:
    """The compiled point location keeps the vectorised form's rules: a point on a shared edge or
    vertex is found in a face holding it, a collinear (zero-area) face is never the answer, a
    NaN or far point gives -1, and a face whose height is off is what the point reads."""
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0], [1, 1, 0], [3, 1, 0]], dtype=np.float64) + [5e6, 5e6, 0]
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [1, 5, 2], [0, 1, 1]], dtype=np.int64)
    v[4, 2] = 7.0  # the centre raised: heights tell which faces answered
    loc = PlanLocator(v, f)
    p = np.array([[1, 0.5], [1, 1], [2, 1], [0.5, 0.5], [0, 0], [9, 9], [np.nan, 1.0], [1.0, 0.0]]) + 5e6
    got = loc.find(p)
    assert got[5] == -1 and got[6] == -1
    assert (got[[0, 1, 2, 3, 4, 7]] >= 0).all() and not (got == 5).any()  # the collinear face never answers
    for k in (0, 1, 2, 3, 4, 7):  # each point is in (or on) the face given for it
        a, b, c = v[f[got[k]], :2] - 5e6
        x = p[k] - 5e6
        def orient(u: np.ndarray, w: np.ndarray, y: np.ndarray) -> float:
            return float((w[0] - u[0]) * (y[1] - u[1]) - (w[1] - u[1]) * (y[0] - u[0]))

        assert min(orient(a, b, x), orient(b, c, x), orient(c, a, x)) >= -1e-12
    assert loc.z(p[[1]])[0] == pytest.approx(7.0) and np.isnan(loc.z(p[[6]]))[0]
    assert loc.z(p[[7]])[0] == pytest.approx(0.0)


def test_split_lr_boundary_edge_is_not_a_crack() -> None:
    o = np.array([700000.0, 5800000.0, 50.0])
    lr = TriMesh(np.array([[0, 0, 0], [10, 0, 1], [0, 10, 2]], float) + o, np.array([[0, 1, 2]]))
    hr = TriMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64))
    v = np.array([[0, 0, 0], [5, 0, 0.5], [10, 0, 1], [0, 10, 2]], float) + o
    m = TriMesh(v, np.array([[0, 1, 3], [1, 2, 3]]), face_data={"part": np.array([1, 1], np.uint8)})
    r = q.check_seams(m, lr, np.zeros(1, bool), hr, np.zeros(0, bool))
    assert r["passed"], r
    m.vertices[1, 1] += 0.01  # now off LR's boundary: a gap
    r = q.check_seams(m, lr, np.zeros(1, bool), hr, np.zeros(0, bool))
    assert not r["passed"] and r["value"] == 2


# --- the fast paths give the old answers --------------------------------------------------


def _union_overlap(xyz: np.ndarray, faces: np.ndarray) -> float:
    """The former definition, for reference: (Σ|area| − area(shapely union)) / area(union)."""
    import shapely

    from collar.mesh import signed_area_2d

    xy = xyz[:, :2] - xyz[np.unique(faces), :2].mean(axis=0)
    tris = xy[faces]
    total = np.abs(signed_area_2d(np.c_[xy, np.zeros(len(xy))], faces)).sum()
    polys = shapely.polygons(np.concatenate([tris, tris[:, :1]], axis=1))
    union = shapely.area(shapely.union_all(polys[shapely.area(polys) > 0]))
    return (total - union) / union


def branched_fan() -> tuple[np.ndarray, np.ndarray]:
    """A disc whose boundary winds twice around its centre: five CCW faces of 144° each.

    Every face is counter-clockwise, every interior edge is used once each way, V − E + F = 1:
    only the angle sum 4π at the centre (a branch point) tells it is a fold covering twice.
    """
    t = np.radians(144.0 * np.arange(5))  # 0, 144, 288, 432 (= 72), 576 (= 216)
    ring = np.c_[10 * np.cos(t), 10 * np.sin(t)]
    xy = np.vstack([[0.0, 0.0], ring]) + [500000.0, 5000000.0]
    xyz = np.c_[xy, np.zeros(len(xy))]
    faces = np.array([[0, 1 + i, 1 + (i + 1) % 5] for i in range(5)])
    return xyz, faces


def test_branched_fold_with_consistent_orientation_is_an_overlap() -> None:
    xyz, f = branched_fan()
    assert q.check_ccw(xyz, f)["passed"]
    m = TriMesh(xyz, f, face_data={"part": np.ones(len(f), np.uint8)})
    assert q.check_orientation(m)["passed"] and q.check_edges_manifold(m)["passed"]
    assert q.check_euler(f, 0)["passed"]
    r = q.check_no_overlap(xyz, f)
    assert not r["passed"] and r["value"] == pytest.approx(_union_overlap(xyz, f), rel=1e-9)


def test_separate_piece_laid_over_the_surface_is_an_overlap(toy: Toy) -> None:
    # a CCW triangle with vertices of its own over the middle of the collar: every local test passes
    k = interior_transition_face(toy)
    c = toy.xyz[toy.faces[k]].mean(axis=0)
    extra = c + np.array([[-2.0, -1.0, 0], [2.0, -1.0, 0], [0.0, 2.0, 0]])
    xyz = np.vstack([toy.xyz, extra])
    n = len(toy.xyz)
    f = np.vstack([toy.faces, [[n, n + 1, n + 2]]])
    assert q.check_ccw(xyz, f)["passed"]
    r = q.check_no_overlap(xyz, f)
    assert not r["passed"] and r["value"] == pytest.approx(_union_overlap(xyz, f), rel=1e-6)


def test_overlap_value_is_the_union_definition(toy: Toy) -> None:
    cases = {"good": (toy.xyz, toy.faces)}
    k = interior_transition_face(toy)
    cases["hole"] = (toy.xyz, np.delete(toy.faces, k, axis=0))
    cases["face twice"] = (toy.xyz, np.concatenate([toy.faces, toy.faces[[k]][:, [1, 2, 0]]]))
    moved = toy.xyz.copy()
    moved[toy.faces[k, 0], 0] += 3.0  # CW faces: the mixed-sign path
    cases["moved vertex"] = (moved, toy.faces)
    mirrored = toy.xyz.copy()
    mirrored[:, 0] = 2 * 500000.0 - mirrored[:, 0]  # every face clockwise, no overlap
    cases["mirrored"] = (mirrored, toy.faces)
    for name, (xyz, f) in cases.items():
        r = q.check_no_overlap(xyz, f)
        ref = _union_overlap(xyz, f)
        assert r["passed"] == (ref <= 1e-9), name
        assert abs(r["value"] - ref) <= 1e-9 * max(1.0, abs(ref)), (name, r["value"], ref)
    assert not q.check_ccw(mirrored, toy.faces)["passed"]


def test_edge_tables_match_unique_on_pairs(model: TriMesh) -> None:
    from collar.mesh import edges_of

    f = np.concatenate([model.faces, model.faces[[3, 7]], model.faces[[5]][:, ::-1], [[0, 0, 1]]])
    m = TriMesh(model.vertices, f)
    he = edges_of(f)
    _, cu = np.unique(np.sort(he, axis=1), axis=0, return_counts=True)
    _, cd = np.unique(he, axis=0, return_counts=True)
    r = q.check_edges_manifold(m)
    assert r["edges"] == len(cu) and r["value"] == int((cu > 2).sum()) and r["max_faces_per_edge"] == cu.max()
    assert q.check_orientation(m)["value"] == int((cd > 1).sum()) > 0
    assert q.check_euler(f, 1)["E"] == len(cu)


def test_plan_locator_agrees_with_matplotlib(toy: Toy) -> None:
    import matplotlib.tri as mtri

    hr, obj = toy.hr, toy.hr_object_face
    f = hr.faces[~obj]
    loc = PlanLocator(hr.vertices, f)
    rng = np.random.default_rng(3)
    v = loc.v[:, :2]
    edge_mid = 0.5 * (v[loc.f[:, 0]] + v[loc.f[:, 1]])
    lo, hi = v.min(0), v.max(0)
    pts = np.concatenate([v, edge_mid, loc.v[loc.f].mean(1)[:, :2], rng.uniform(lo - 1, hi + 1, (3000, 2))])
    tri = mtri.Triangulation(v[:, 0] - loc.origin[0], v[:, 1] - loc.origin[1], loc.f)
    want = tri.get_trifinder()(pts[:, 0] - loc.origin[0], pts[:, 1] - loc.origin[1])
    got = loc.find(pts)
    assert np.array_equal(got < 0, want < 0)
    zi = mtri.LinearTriInterpolator(tri, loc.v[:, 2])(pts[:, 0] - loc.origin[0], pts[:, 1] - loc.origin[1])
    assert np.allclose(loc.z(pts), zi.filled(np.nan), atol=1e-9, equal_nan=True)
    # restricted to the points it will be asked for: the same answers there
    near = pts[::7]
    sub = PlanLocator(hr.vertices, f, near=near)
    assert np.array_equal(sub.find(near) >= 0, got[::7] >= 0)
    assert np.allclose(sub.z(near), loc.z(near), equal_nan=True, atol=0)


def test_kendall_tau_matches_scipy() -> None:
    from scipy.stats import kendalltau

    rng = np.random.default_rng(5)
    for n in range(3, 11):
        for _ in range(20):
            y = rng.integers(0, 4, n).astype(float) if rng.random() < 0.5 else rng.normal(size=n)
            want = kendalltau(np.arange(n), y).statistic
            got = q.kendall_tau_b_vs_rank(y)
            assert (np.isnan(want) and np.isnan(got)) or got == want


def test_run_checks_progress_advances_to_one(toy: Toy, model: TriMesh) -> None:
    """The check step reports fractions done, rising, ending at 1 (the bar moves within it)."""
    seen: list[float] = []
    q.run_checks(model, lr=toy.lr, lr_keep_face=toy.lr_keep_face, hr=toy.hr, hr_object_face=toy.hr_object_face,
                 transition_xyz=toy.xyz, transition_faces=toy.faces, n_inner_borders=1, outer_border_xy=toy.outer_xy,
                 d_n=toy.d_n, progress=seen.append)
    assert len(seen) >= 3 and seen == sorted(seen) and 0 < seen[0] < 1 and seen[-1] == 1.0


def test_faces_near_is_a_superset_of_the_faces_under_the_points() -> None:
    """The collar locator's pre-filter keeps every face a queried point lies in (its answers
    are those of the full locator), and drops faces far from every point."""
    from collar_testing.dem import grid_faces

    n = 60
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
    v = np.c_[5e5 + i.ravel() * 0.5, 5e6 + j.ravel() * 0.5, np.zeros(i.size)]
    f = grid_faces(n, n)
    rng = np.random.default_rng(3)
    pts = np.c_[5e5 + rng.uniform(2, 10, 200), 5e6 + rng.uniform(2, 10, 200)]
    keep = q.faces_near(v, f, pts)
    full = q.PlanLocator(v, f).find(pts)
    assert keep[full].all()
    assert keep.sum() < len(f) / 4
    assert np.array_equal(q.collar_locator(TriMesh(v, f), np.zeros(len(f), bool), near=pts).z(pts),
                          q.PlanLocator(v, f).z(pts))
