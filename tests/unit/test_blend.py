"""Step 3 (blend.py): geodesic distances against closed forms, exact paths and the former banded
solver on random collars, weights, blended heights."""

from __future__ import annotations

import dataclasses
import heapq

import numpy as np
import pytest
import shapely

from collar.blend import blend, geodesic_distances, normalised_distance, weight
from collar.errors import InputError
from collar.triangulate import triangulate_transition
from collar_testing.banded_eikonal import banded_distances, dijkstra_distances
from collar_testing.synthetic import U_INNER, U_OUTER, annulus_case, build_case, two_inner_case, u_case

# The stated accuracy of collar.blend.geodesic_distances: |d - d_true| <= REL * d_true + ABS_H * h
REL, ABS_H = 0.01, 0.5


def _local_h(mesh, xy):
    """The ``h`` of the stated tolerance (N,): the longer of the longest zone-C edge at each
    vertex and the median zone-C edge length."""
    f = mesh.faces[mesh.face_in_zone_c]
    h = np.zeros(len(xy))
    for i, j in [(0, 1), (1, 2), (2, 0)]:
        L = np.hypot(*(xy[f[:, i]] - xy[f[:, j]]).T)
        np.maximum.at(h, f[:, i], L)
        np.maximum.at(h, f[:, j], L)
    return np.maximum(h, np.median(np.hypot(*(xy[f[:, 0]] - xy[f[:, 1]]).T)))


@pytest.fixture(scope="module")
def annulus():
    case = annulus_case(h=0.4)
    mesh = triangulate_transition(case.inp)
    return case, mesh, geodesic_distances(mesh)


def test_annulus_closed_form(annulus):
    case, m, (d_in, d_out) = annulus
    xy = m.xyz[:, :2] - case.offset
    zc = m.in_zone_c
    pts = shapely.points(xy[zc])
    # exact distance to the polygonal borders (the mesh edges); circle: r - r_in, r_out - r
    t_in = shapely.distance(pts, case.inner_polygons[0].exterior)
    t_out = shapely.distance(pts, case.outer_polygon.exterior)
    r = np.hypot(*xy[zc].T)
    sag = case.h**2 / (8 * case.meta["r_in"])  # polygon vs circle
    assert np.abs(t_in - (r - case.meta["r_in"])).max() < sag + 1e-9
    h = _local_h(m, xy)[zc]
    for d, t in [(d_in[zc], t_in), (d_out[zc], t_out)]:
        err = np.abs(d - t)
        assert (err <= REL * t + ABS_H * h).all(), err.max()
        assert np.mean(err) < 0.05 * case.h
    # plain straight-line distance is right here; check the closed form too
    np.testing.assert_allclose(d_in[zc], r - case.meta["r_in"], atol=REL * 5 + ABS_H * h.max())
    assert (d_in[m.on_inner_border] == 0).all() and (d_out[m.on_outer_border] == 0).all()
    assert (d_out[~zc] == 0).all() and np.isnan(d_in[~zc]).all()


def _exact_geodesic(domain: shapely.Polygon, source: shapely.Geometry, corners: np.ndarray,
                    q: np.ndarray, step: float = 0.01) -> np.ndarray:
    """Exact shortest path inside `domain` from points q (k,2) to `source` (polygon boundary).

    Paths bend only at domain corners; the last leg goes to the nearest *visible* source point
    (source sampled every `step`, error <= step/2 on the last leg's length is second order).
    """
    dom = domain.buffer(1e-9)
    shapely.prepare(dom)
    samp = np.asarray([source.interpolate(s).coords[0] for s in np.arange(0, source.length, step)])

    def vis(a, b):
        return dom.covers(shapely.LineString([a, b]))

    def direct(p):
        d = np.hypot(*(samp - p).T)
        for k in np.argsort(d)[:400]:
            if vis(p, samp[k]):
                return d[k]
        return np.inf

    nc = len(corners)
    base = np.array([direct(c) for c in corners])
    # Dijkstra over corners
    D = base.copy()
    heap = [(D[i], i) for i in range(nc)]
    heapq.heapify(heap)
    done = np.zeros(nc, bool)
    while heap:
        dv, v = heapq.heappop(heap)
        if done[v]:
            continue
        done[v] = True
        for u in range(nc):
            if not done[u] and vis(corners[v], corners[u]):
                du = dv + np.hypot(*(corners[u] - corners[v]))
                if du < D[u]:
                    D[u] = du
                    heapq.heappush(heap, (du, u))
    out = np.empty(len(q))
    for i, p in enumerate(q):
        best = direct(p)
        for v in range(nc):
            if vis(p, corners[v]):
                best = min(best, np.hypot(*(p - corners[v])) + D[v])
        out[i] = best
    return out


def test_u_shape_geodesic_vs_straight_line():
    case = u_case()
    m = triangulate_transition(case.inp)
    d_in, d_out = geodesic_distances(m)
    xy = m.xyz[:, :2] - case.offset
    zc = m.in_zone_c & ~m.on_inner_border & ~m.on_outer_border
    rng = np.random.default_rng(1)
    idx = rng.choice(np.flatnonzero(zc), 60, replace=False)
    # make sure the far arm (behind the notch) is sampled
    far = np.flatnonzero(zc & (xy[:, 0] > 7.5) & (xy[:, 1] > 7))
    idx = np.unique(np.r_[idx, far[:: max(1, len(far) // 15)]])
    domain = case.zone_c
    corners = np.vstack([U_OUTER, U_INNER])
    t_in = _exact_geodesic(domain, case.inner_polygons[0].exterior, corners, xy[idx])
    t_out = _exact_geodesic(domain, case.outer_polygon.exterior, corners, xy[idx])
    h = _local_h(m, xy)[idx]
    for d, t in [(d_in[idx], t_in), (d_out[idx], t_out)]:
        assert (np.abs(d - t) <= REL * t + ABS_H * h).all(), np.abs(d - t).max()
    straight = shapely.distance(shapely.points(xy[idx]), case.inner_polygons[0].exterior)
    wrong = np.abs(straight - t_in) / t_in
    assert wrong.max() > 0.2  # the straight line is badly wrong somewhere ...
    bad = wrong > 0.2
    assert (np.abs(d_in[idx][bad] - t_in[bad]) / t_in[bad] < 0.03).all()  # ... and we are not


def test_two_inner_borders():
    case = two_inner_case()
    m = triangulate_transition(case.inp)
    d_in, d_out = geodesic_distances(m)
    xy = m.xyz[:, :2] - case.offset
    zc = m.in_zone_c
    pts = shapely.points(xy[zc])
    t_in = np.minimum(*[shapely.distance(pts, p.exterior) for p in case.inner_polygons])
    h = _local_h(m, xy)[zc]
    assert (np.abs(d_in[zc] - t_in) <= REL * t_in + ABS_H * h).all()


def _star(rng, k: int, r0: float, amp: float) -> np.ndarray:
    """A random star-shaped polygon around 0 (k corners at random angles and radii): reflex corners."""
    t = np.sort(rng.uniform(0, 2 * np.pi, k))
    r = r0 * (1 + amp * rng.uniform(-1, 1, k))
    return np.c_[r * np.cos(t), r * np.sin(t)]


def _random_collar(seed: int):
    rng = np.random.default_rng(seed)
    outer = _star(rng, int(rng.integers(6, 12)), 10.0, 0.35)
    inner = _star(rng, int(rng.integers(4, 8)), 3.0, 0.3) + rng.uniform(-1, 1, 2)
    case = build_case(outer, [inner], 0.35, 2.5, seed=seed)
    return case, triangulate_transition(case.inp)


# seeds whose synthetic HR mesh builds without Steiner points (6 and 14 do not)
RANDOM_SEEDS = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12, 13, 15]


@pytest.mark.parametrize("seed", RANDOM_SEEDS)
def test_random_collar_exact_where_visible_and_like_the_banded_solver(seed):
    """Random star-shaped collars (reflex corners on both borders, LR crossings on the outer one):

    * at every zone-C vertex whose shortest straight segment to a border stays inside zone C the
      geodesic distance is that segment's length (exact): the stated tolerance must hold there;
    * the fast marching never exceeds the Dijkstra distance along zone-C edges (a true upper
      bound; no clip does it, the edge updates do);
    * the former banded Gauss-Seidel solver (independent code, other order of evaluation, kept in
      collar_testing.banded_eikonal) agrees: within twice the tolerance everywhere (both are
      within it of the truth) and on average within 1 % of h.
    """
    case, m = _random_collar(seed)
    d_in, d_out = geodesic_distances(m)
    o_in, o_out = banded_distances(m)
    j_in, j_out = dijkstra_distances(m)
    xy = m.xyz[:, :2] - case.offset
    zc = m.in_zone_c
    h = _local_h(m, xy)[zc]
    dom = case.zone_c.buffer(1e-9)
    shapely.prepare(dom)
    pts = shapely.points(xy[zc])
    for d, old, dij, ring in [(d_in, o_in, j_in, case.inner_polygons[0].exterior),
                              (d_out, o_out, j_out, case.outer_polygon.exterior)]:
        d, old, dij = d[zc], old[zc], dij[zc]
        exact = shapely.distance(pts, ring)
        visible = shapely.covers(dom, shapely.shortest_line(pts, ring))
        assert visible.mean() > 0.9
        err = np.abs(d - exact)[visible]
        assert (err <= REL * exact[visible] + ABS_H * h[visible]).all(), (err / h[visible]).max()
        assert (d <= dij * (1 + 1e-12) + 1e-12).all(), (d - dij).max()
        diff = np.abs(d - old)
        assert (diff <= 2 * (REL * old + ABS_H * h)).all(), (diff / h).max()
        assert diff.mean() < 0.01 * np.median(h)


def test_geodesic_distances_deterministic_and_order_free():
    """Same input, same bits; and renumbering the faces (another order of the same triangulation)
    changes nothing beyond rounding: the heap order is the distances', not the input's."""
    case, m = _random_collar(3)
    a = geodesic_distances(m)
    b = geodesic_distances(m)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    perm = np.random.default_rng(0).permutation(len(m.faces))
    m2 = dataclasses.replace(m, faces=m.faces[perm], face_in_zone_c=m.face_in_zone_c[perm])
    for x, y in zip(a, geodesic_distances(m2)):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------
def test_weight_spline_eq3():
    d = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(weight(d), [0.0, 0.125, 0.5, 0.875, 1.0])
    assert weight(0.0) == 0.0 and weight(1.0) == 1.0
    e = 1e-6
    # C1 at 0.5, zero slope at both ends
    left = (weight(0.5) - weight(0.5 - e)) / e
    right = (weight(0.5 + e) - weight(0.5)) / e
    assert left == pytest.approx(2.0, rel=1e-4) and right == pytest.approx(2.0, rel=1e-4)
    assert (weight(e) - weight(0.0)) / e == pytest.approx(0.0, abs=1e-5)
    assert (weight(1.0) - weight(1.0 - e)) / e == pytest.approx(0.0, abs=1e-5)
    x = np.linspace(0, 1, 101)
    assert (np.diff(weight(x)) >= 0).all()


def test_weight_other_kinds():
    x = np.linspace(0, 1, 11)
    np.testing.assert_array_equal(weight(x, "linear"), x)
    np.testing.assert_allclose(weight(x, "power:2.5"), x**2.5)
    for bad in ["cubic", "power:-1", "power:x", "power:0"]:
        with pytest.raises(InputError):
            weight(x, bad)


def test_normalised_distance_ends():
    d_in = np.array([0.0, 1.0, 3.0, np.nan])
    d_out = np.array([2.0, 0.0, 1.0, 0.0])
    dn = normalised_distance(d_in, d_out, np.array([True, True, True, False]))
    np.testing.assert_array_equal(dn, [1.0, 0.0, 0.25, 0.0])


@pytest.mark.parametrize("kind", ["spline", "linear", "power:3"])
def test_blend_heights(annulus, kind):
    case, m, _ = annulus
    res = blend(m, kind)
    ib, ob = m.on_inner_border, m.on_outer_border
    assert (res.d_n[ib] == 1.0).all() and (res.d_n[ob] == 0.0).all()
    assert (res.d_n[~m.in_zone_c] == 0.0).all()
    np.testing.assert_array_equal(res.z[ib], m.xyz[ib, 2])  # HR z, bit for bit
    np.testing.assert_array_equal(res.z[ob], m.z_low[ob])  # LR z
    np.testing.assert_array_equal(res.z[~m.in_zone_c], m.z_low[~m.in_zone_c])
    zc = m.in_zone_c
    lo = np.minimum(m.z_low[zc], m.z_high[zc]) - 1e-12
    hi = np.maximum(m.z_low[zc], m.z_high[zc]) + 1e-12
    assert ((res.z[zc] >= lo) & (res.z[zc] <= hi)).all()
    # d_n follows the annulus: (r_out - r) / (r_out - r_in)
    xy = m.xyz[:, :2] - case.offset
    r = np.hypot(*xy.T)
    expect = (case.meta["r_out"] - r[zc]) / (case.meta["r_out"] - case.meta["r_in"])
    assert np.abs(res.d_n[zc] - expect).max() < 0.05
    # outside the outer border the surface is the LR surface
    out_v = np.unique(m.faces[~m.face_in_zone_c].ravel())
    np.testing.assert_allclose(res.z[out_v], case.lr_z(m.xyz[out_v, :2]), atol=1e-9)


def test_blend_unknown_weight(annulus):
    _, m, _ = annulus
    with pytest.raises(InputError, match="unknown weight"):
        blend(m, "cosine")


def test_blend_reports_progress_within_the_step(annulus):
    """The fraction moves inside step 3 (two marching passes), never backwards, and ends at 1,
    and the result is the same with or without a progress callback."""
    _, m, _ = annulus
    seen: list[float] = []
    res = blend(m, "spline", progress=seen.append)
    assert len(seen) >= 10
    assert all(b >= a for a, b in zip(seen, seen[1:])), seen
    assert 0.0 < seen[0] <= 0.2 and seen[-1] == pytest.approx(1.0)
    assert any(0.3 < f < 0.7 for f in seen)  # between the two sweeps, not only at the ends
    np.testing.assert_array_equal(res.z, blend(m, "spline").z)
