"""Synthetic cases with known answers, end to end: SQL step 1, worker steps 2–3, result tables."""

from __future__ import annotations

import numpy as np
import psycopg
import shapely

from collar.mesh import ORIGIN_HR, TriMesh
from collar_testing import synthetic
from collar_testing.pipeline import failed_checks, load_case, rings_geojson, run_case

# no simplification here: triangle size does not grow yet, the density check cannot pass
NO_SIMPLIFY = ("density_grows_outward",)


def _case_meshes(case: synthetic.SyntheticCase) -> tuple[TriMesh, TriMesh, dict]:
    return (TriMesh(case.hr_xyz, case.hr_faces), TriMesh(case.lr_xyz, case.lr_faces),
            rings_geojson(case.outer_xy, case.inner_xy))


def test_concentric_circles_have_the_closed_form_d_n(db: psycopg.Connection, dsn: str) -> None:
    case = synthetic.annulus_case()
    load_case(db, *_case_meshes(case))
    run_id, row, v, faces = run_case(db, dsn)
    r = np.hypot(v["x"], v["y"])
    r_in, r_out = case.meta["r_in"], case.meta["r_out"]
    inside = (r > r_in + 1e-6) & (r < r_out - 1e-6)
    exact = (r_out - r[inside]) / (r_out - r_in)
    # circles are polygons with edges of ~h: their sagitta h^2/(8 r_in) bounds the model error
    assert np.abs(v["d_n"][inside] - exact).max() < 0.02
    # d_n is 1 on the inner border, 0 on the outer one and outside it
    assert np.allclose(v["d_n"][r <= r_in + 1e-9], 1.0) and np.allclose(v["d_n"][r >= r_out - 1e-9], 0.0)
    # eq. 1 with the spline weight
    lam = np.where(v["d_n"] <= 0.5, 2 * v["d_n"] ** 2, -2 * v["d_n"] ** 2 + 4 * v["d_n"] - 1)
    assert np.allclose(v["lambda"], lam, atol=1e-12)
    zc = inside & np.isfinite(v["z_high"])
    assert np.allclose(v["z"][zc], v["z_low"][zc] + lam[zc] * (v["z_high"][zc] - v["z_low"][zc]), atol=1e-9)
    assert failed_checks(row, NO_SIMPLIFY) == []
    counts = row["counts"]
    assert counts["transition_faces"] == len(faces) > 0


def test_u_shaped_collar_uses_geodesic_distance(db: psycopg.Connection, dsn: str) -> None:
    case = synthetic.u_case()
    load_case(db, *_case_meshes(case))
    _, row, v, _ = run_case(db, dsn)
    # a point at the bottom of the right arm: the straight line to the object crosses the notch
    xy = np.column_stack([v["x"], v["y"]])
    zone_c = case.zone_c
    inner = shapely.Polygon(synthetic.U_INNER)
    pick = np.flatnonzero((xy[:, 0] > 8) & (xy[:, 1] > 8) & (v["d_n"] > 0) & (v["d_n"] < 1))
    assert len(pick), "no transition vertex in the right arm"
    i = pick[0]
    straight = shapely.distance(inner.exterior, shapely.Point(xy[i]))
    # the geodesic goes around the notch corner (3, 3)..(7, 3): much longer than straight
    path = shapely.LineString([xy[i], (7, 3), (3, 3)]).length + shapely.distance(inner.exterior, shapely.Point(3, 3))
    assert path > 1.2 * straight
    d_out = shapely.distance(zone_c.exterior, shapely.Point(xy[i]))
    d_n_geodesic = d_out / (d_out + path)
    d_n_straight = d_out / (d_out + straight)
    assert abs(v["d_n"][i] - d_n_geodesic) < abs(v["d_n"][i] - d_n_straight)
    assert failed_checks(row, NO_SIMPLIFY) == []


def test_two_inner_borders(db: psycopg.Connection, dsn: str) -> None:
    case = synthetic.two_inner_case()
    load_case(db, *_case_meshes(case))
    _, row, v, faces = run_case(db, dsn)
    euler = [c for c in row["report"]["checks"] if c["name"] == "euler_characteristic"][0]
    assert euler["passed"] is True
    assert row["counts"]["hr_object_faces"] > 0
    assert failed_checks(row, NO_SIMPLIFY) == []


def test_georeferenced_coordinates_keep_their_millimetres(db: psycopg.Connection, dsn: str) -> None:
    case = synthetic.georef_annulus_case()
    load_case(db, *_case_meshes(case), srid=25832)
    _, row, v, _ = run_case(db, dsn)
    hr = v["origin"] == ORIGIN_HR
    src = case.hr_xyz[v["source_vertex_id"][hr]]
    assert (v["x"][hr] == src[:, 0]).all() and (v["y"][hr] == src[:, 1]).all()
    srid = db.execute("SELECT DISTINCT ST_SRID(geom) FROM model.transition_faces").fetchall()
    assert srid == [(25832,)]
    assert failed_checks(row, NO_SIMPLIFY) == []


def _overhang_case() -> tuple[TriMesh, TriMesh, dict, np.ndarray]:
    """HR grid collar around a 4 x 4 m building: vertical walls, and a roof whose eaves
    overhang the collar by 0.5 m in plan (a manifold 3D object). Returns the eave face ids."""
    n, h = 41, 0.5
    xs, ys = np.meshgrid(np.arange(n) * h, np.arange(n) * h)
    def ground(x):
        return 100 + 0.02 * x
    idx = np.arange(n * n).reshape(n, n)
    v = np.column_stack([xs.ravel(), ys.ravel(), ground(xs.ravel())])
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    quad_in = (xs[:-1, :-1].ravel() >= 8) & (xs[:-1, :-1].ravel() < 12) & (ys[:-1, :-1].ravel() >= 8) & (ys[:-1, :-1].ravel() < 12)
    faces = [np.column_stack([a, b, c])[~quad_in], np.column_stack([a, c, d])[~quad_in]]
    # the inner border: grid vertices on the square 8..12, counter-clockwise
    i0, i1 = 16, 24
    ring = ([idx[i0, j] for j in range(i0, i1)] + [idx[i, i1] for i in range(i0, i1)]
            + [idx[i1, j] for j in range(i1, i0, -1)] + [idx[i, i0] for i in range(i1, i0, -1)])
    ring = np.array(ring)
    k = len(ring)
    base = v[ring]
    top = base.copy()
    top[:, 2] = ground(base[:, 0]) + 3.0
    eave = base.copy()
    eave[:, :2] = 10 + (base[:, :2] - 10) * (2.5 / 2.0)  # 0.5 m beyond the walls
    eave[:, 2] = top[:, 2] - 0.1
    t0 = len(v)
    e0 = t0 + k
    apex = e0 + k
    v = np.vstack([v, top, eave, [[10.0, 10.0, 104.5]]])
    nxt = np.roll(np.arange(k), -1)
    walls = np.concatenate([np.column_stack([ring, ring[nxt], t0 + nxt]), np.column_stack([ring, t0 + nxt, t0 + np.arange(k)])])
    eaves = np.concatenate([np.column_stack([t0 + np.arange(k), t0 + nxt, e0 + nxt]),
                            np.column_stack([t0 + np.arange(k), e0 + nxt, e0 + np.arange(k)])])
    roof = np.column_stack([e0 + np.arange(k), e0 + nxt, np.full(k, apex)])
    n_before = sum(len(f) for f in faces) + len(walls)
    faces = np.concatenate(faces + [walls, eaves, roof])
    eave_ids = np.arange(n_before, n_before + len(eaves))
    lxs, lys = np.meshgrid(np.arange(-10, 31, 5.0), np.arange(-10, 31, 5.0))
    lv = np.column_stack([lxs.ravel(), lys.ravel(), ground(lxs.ravel()) - 0.1])
    m = lxs.shape[0]
    li = np.arange(m * m).reshape(m, m)
    la, lb, lc, ld = li[:-1, :-1].ravel(), li[:-1, 1:].ravel(), li[1:, 1:].ravel(), li[1:, :-1].ravel()
    lf = np.concatenate([np.column_stack([la, lb, lc]), np.column_stack([la, lc, ld])])
    return TriMesh(v, faces), TriMesh(lv, lf), rings_geojson(None, [v[ring, :2]]), eave_ids


def test_overhang_is_object_not_collar(db: psycopg.Connection, dsn: str) -> None:
    hr, lr, borders, eaves = _overhang_case()
    load_case(db, hr, lr, borders)
    run_id, row, v, _ = run_case(db, dsn)
    zones = dict(db.execute("SELECT face_id, zone FROM model.run_hr_faces WHERE run_id = %s AND face_id = ANY(%s)",
                            (run_id, eaves.tolist())).fetchall())
    assert len(zones) == len(eaves) and set(zones.values()) == {"A"}, "the eaves overhang zone C but belong to the object"
    assert row["counts"]["hr_object_faces"] == 2 * 32 + 2 * 32 + 32  # walls + eaves (2 per ring edge) + roof fan
    # heights under the eaves come from the collar ground, not from the eaves 3 m above
    under = (v["x"] > 12.1) & (v["x"] <= 12.5) & (v["y"] >= 8) & (v["y"] <= 12)
    assert under.any() and (v["z"][under] < 101).all()
    assert failed_checks(row, NO_SIMPLIFY) == []
