"""Independent checker for step 4 (simplification). Shares no code with collar.simplify.

The vertical error between two height-field TINs over the same plan domain is measured
exactly on their overlay: both are piecewise linear, and so is eps (on the original
triangles), so ``|z_simp - z_orig| - eps`` is convex on each overlay cell and its maximum is
attained at cell corners, i.e. at the vertices of either TIN and at the crossings of original
edges with simplified edges. Point location uses matplotlib's trapezoid map; edge pairs come
from a shapely STRtree (spatial bucketing), their crossings are computed vectorised in numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.tri import TrapezoidMapTriFinder, Triangulation
from shapely import STRtree, linestrings


@dataclass
class ErrorReport:
    max_excess: float  # max of |z_simp - z_orig| - eps over the overlay corners
    max_abs_dz: float  # max |z_simp - z_orig|
    n_points: int  # corners evaluated
    n_crossings: int
    n_outside: int  # corners outside the simplified domain (skipped)
    scale: float


def _tin_eval(vx, vy, vz, faces, px, py, extra=None):
    """Linear interpolation of vz (and extra) at points (px, py) on TIN (vx, vy, faces).

    Returns (z, extra_z, inside mask). Points the trapezoid map misses (rounding at the
    domain boundary) are retried by brute force against the nearest triangles.
    """
    used = np.unique(faces)
    remap = np.full(len(vx), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    tri = Triangulation(vx[used], vy[used], remap[faces])
    finder = TrapezoidMapTriFinder(tri)
    t = np.asarray(finder(px, py), dtype=np.int64)
    miss = np.flatnonzero(t < 0)
    if len(miss):
        cx = vx[faces].mean(axis=1)
        cy = vy[faces].mean(axis=1)
        for i in miss:  # few points: brute force over the 16 nearest triangles
            d = (cx - px[i]) ** 2 + (cy - py[i]) ** 2
            cand = np.argsort(d)[:16]
            w = _bary(vx, vy, faces[cand], px[i : i + 1].repeat(len(cand)), py[i : i + 1].repeat(len(cand)))
            mn = w.min(axis=1)
            j = int(np.argmax(mn))
            if mn[j] > -1e-9:
                t[i] = cand[j]
    inside = t >= 0
    tt = np.where(inside, t, 0)
    w = _bary(vx, vy, faces[tt], px, py)
    z = (w * vz[faces[tt]]).sum(axis=1)
    ez = None if extra is None else (w * extra[faces[tt]]).sum(axis=1)
    return z, ez, inside


def _bary(vx, vy, tri, px, py):
    ax, ay = vx[tri[:, 0]], vy[tri[:, 0]]
    bx, by = vx[tri[:, 1]], vy[tri[:, 1]]
    cx, cy = vx[tri[:, 2]], vy[tri[:, 2]]
    d = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    w0 = ((bx - px) * (cy - py) - (by - py) * (cx - px)) / d
    w1 = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / d
    return np.stack([w0, w1, 1.0 - w0 - w1], axis=1)


def _unique_edges(faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def measure_error(orig_v, orig_f, simp_v, simp_f, eps=None) -> ErrorReport:
    """Exact max of ``|z_simp - z_orig| - eps`` over the plan overlay of the two TINs.

    Parameters
    ----------
    orig_v : (n, 3) float64, orig_f : (m, 3) int64
        Original TIN. ``eps`` : (n,) float64 per original vertex (None: 0).
    simp_v : (n2, 3) float64, simp_f : (m2, 3) int64
        Simplified TIN (its own vertex array; may be the original one).
    """
    orig_v = np.asarray(orig_v, np.float64)
    simp_v = np.asarray(simp_v, np.float64)
    eps = np.zeros(len(orig_v)) if eps is None else np.asarray(eps, np.float64)
    c = orig_v.min(axis=0)  # local origin for both
    ov = orig_v - c
    sv = simp_v - c
    scale = max(1.0, float(np.ptp(ov[:, 0])), float(np.ptp(ov[:, 1])), float(np.ptp(ov[:, 2])))
    # 1. original vertices (used ones) in the simplified TIN; 2. simplified vertices in the original
    ex1, dz1, out1 = _vertices_on(ov, orig_f, sv, simp_f, eps, simplified_in_original=False)
    ex2, dz2, out2 = _vertices_on(ov, orig_f, sv, simp_f, eps, simplified_in_original=True)
    # 3. crossings of original edges with simplified edges
    ex3, dz3, ncross = _crossing_corners(ov, orig_f, sv, simp_f, eps, scale)
    ex = np.concatenate([ex1, ex2, *ex3])
    dz = np.concatenate([dz1, dz2, *dz3])
    return ErrorReport(
        max_excess=float(ex.max()) if len(ex) else 0.0,
        max_abs_dz=float(dz.max()) if len(dz) else 0.0,
        n_points=int(len(ex)),
        n_crossings=ncross,
        n_outside=out1 + out2,
        scale=scale,
    )


def _vertices_on(ov, orig_f, sv, simp_f, eps, *, simplified_in_original: bool):
    """Corners at the vertices of one TIN, evaluated on the other: (excess, |dz|, number outside).

    ``eps`` lives on the original vertices: read directly there, interpolated at simplified ones."""
    if simplified_in_original:
        su = np.unique(simp_f)
        zo, eo, ins = _tin_eval(ov[:, 0], ov[:, 1], ov[:, 2], orig_f, sv[su, 0], sv[su, 1], extra=eps)
        d = np.abs(sv[su, 2] - zo)[ins]
        return d - eo[ins], d, int((~ins).sum())
    ou = np.unique(orig_f)
    zs, _, ins = _tin_eval(sv[:, 0], sv[:, 1], sv[:, 2], simp_f, ov[ou, 0], ov[ou, 1])
    d = np.abs(zs - ov[ou, 2])[ins]
    return d - eps[ou][ins], d, int((~ins).sum())


def _crossing_corners(ov, orig_f, sv, simp_f, eps, scale):
    """Corners where original edges properly cross simplified edges (STRtree buckets of 200k query
    edges, numpy math): (excess chunks, |dz| chunks, number of crossings)."""
    eo_ = _unique_edges(orig_f)
    es_ = _unique_edges(simp_f)
    excess: list[np.ndarray] = []
    dzs: list[np.ndarray] = []
    ncross = 0
    if not (len(es_) and len(eo_)):
        return excess, dzs, ncross
    lo = linestrings(np.stack([ov[eo_[:, 0], :2], ov[eo_[:, 1], :2]], axis=1))
    ls = linestrings(np.stack([sv[es_[:, 0], :2], sv[es_[:, 1], :2]], axis=1))
    tree = STRtree(lo)
    for chunk in range(0, len(ls), 200_000):
        qi, oi = tree.query(ls[chunk : chunk + 200_000], predicate="intersects")
        qi = qi + chunk
        a = ov[eo_[oi, 0]]
        b = ov[eo_[oi, 1]]
        p = sv[es_[qi, 0]]
        q = sv[es_[qi, 1]]
        ok, oa, ob, op, oq = _proper_crossings(a, b, p, q, scale)
        t = np.clip(oa[ok] / (oa[ok] - ob[ok]), 0, 1)
        u = np.clip(op[ok] / (op[ok] - oq[ok]), 0, 1)
        ea = eps[eo_[oi[ok], 0]]
        eb = eps[eo_[oi[ok], 1]]
        z_o = a[ok, 2] + t * (b[ok, 2] - a[ok, 2])
        z_s = p[ok, 2] + u * (q[ok, 2] - p[ok, 2])
        d = np.abs(z_s - z_o)
        excess.append(d - (ea + t * (eb - ea)))
        dzs.append(d)
        ncross += int(ok.sum())
    return excess, dzs, ncross


def _proper_crossings(a, b, p, q, scale):
    """Which segment pairs ab, pq cross properly, from orientations (well conditioned): a and b
    strictly on opposite sides of line pq, p and q strictly on opposite sides of line ab. Touching
    and collinear pairs meet at vertices, which the vertex corners evaluated already. Returns the
    mask and the four orientations (a, b against pq; p, q against ab)."""

    def orient(o, d, x):
        return (d[:, 0] - o[:, 0]) * (x[:, 1] - o[:, 1]) - (d[:, 1] - o[:, 1]) * (x[:, 0] - o[:, 0])

    oa = orient(p, q, a)
    ob = orient(p, q, b)
    op = orient(a, b, p)
    oq = orient(a, b, q)
    lr = np.hypot(*(b[:, :2] - a[:, :2]).T)
    lq = np.hypot(*(q[:, :2] - p[:, :2]).T)
    noise = 1e-13 * scale
    ok = ((np.abs(oa) > noise * lq) & (np.abs(ob) > noise * lq) & (np.sign(oa) != np.sign(ob))
          & (np.abs(op) > noise * lr) & (np.abs(oq) > noise * lr) & (np.sign(op) != np.sign(oq)))
    return ok, oa, ob, op, oq


def _euler(faces):
    v = len(np.unique(faces))
    e = len(_unique_edges(faces))
    return v - e + len(faces)


def _boundary(faces):
    he = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(he, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    b = he[cnt[inv.ravel()] == 1]
    return set(map(tuple, b.tolist()))


def check_simplification(vertices, faces, eps, keep, out_faces, *, rtol=1e-9, frozen=None,
                         out_vertices=None, min_angle_deg=0.0) -> ErrorReport:
    """Assert every step-4 guarantee for a result; return the error report.

    ``out_faces`` index ``vertices`` (or ``out_vertices`` when given, which must then be
    input vertices with identical coordinates).
    """
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    out_faces = np.asarray(out_faces, np.int64)
    if out_vertices is not None:  # map back to input indices, coordinates must be identical
        key = {tuple(r): i for i, r in enumerate(vertices.tolist())}
        idx = np.array([key.get(tuple(r), -1) for r in np.asarray(out_vertices).tolist()])
        assert (idx >= 0).all(), "output vertex not among input vertices (coordinates differ)"
        out_faces = idx[out_faces]
    used = np.unique(out_faces)
    if keep is not None:
        keep = np.asarray(keep, bool)
        assert np.array_equal(np.flatnonzero(keep), used), "keep mask != vertices used by faces"
    if frozen is not None:
        fz = np.asarray(frozen, bool) & np.isin(np.arange(len(vertices)), np.unique(faces))
        assert np.isin(np.flatnonzero(fz), used).all(), "a frozen vertex was removed"
    # CCW, non-degenerate, no slivers below min_angle_deg
    a, b, c = (vertices[out_faces[:, i], :2] for i in range(3))
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    assert (area2 > 0).all(), f"{int((area2 <= 0).sum())} faces clockwise or degenerate"
    if min_angle_deg > 0:
        la = np.linalg.norm(b - c, axis=1)
        lb = np.linalg.norm(c - a, axis=1)
        lc = np.linalg.norm(a - b, axis=1)
        sides = np.sort(np.stack([la, lb, lc], 1), axis=1)
        sinmin = area2 / (sides[:, 1] * sides[:, 2])
        assert (sinmin >= np.sin(np.radians(min_angle_deg)) * (1 - 1e-9)).all(), "sliver"
    # same plan area, same boundary, same Euler characteristic
    oa, ob, oc = (vertices[faces[:, i], :2] for i in range(3))
    oarea2 = (ob[:, 0] - oa[:, 0]) * (oc[:, 1] - oa[:, 1]) - (ob[:, 1] - oa[:, 1]) * (oc[:, 0] - oa[:, 0])
    assert abs(area2.sum() - oarea2.sum()) <= 1e-9 * abs(oarea2.sum()), "plan area changed"
    assert _boundary(out_faces) == _boundary(faces), "boundary edges changed"
    assert _euler(out_faces) == _euler(faces), "Euler characteristic changed"
    # no two faces share a directed edge (manifold, consistently oriented)
    he = np.concatenate([out_faces[:, [0, 1]], out_faces[:, [1, 2]], out_faces[:, [2, 0]]])
    assert len(np.unique(he, axis=0)) == len(he), "directed edge used twice"
    rep = measure_error(vertices, faces, vertices, out_faces, eps)
    assert rep.n_outside == 0, f"{rep.n_outside} overlay corners outside the simplified domain"
    assert rep.max_excess <= rtol * rep.scale, (
        f"simplified surface leaves the tolerance: max(|dz| - eps) = {rep.max_excess:.3e} "
        f"> {rtol * rep.scale:.3e}"
    )
    return rep


# --------------------------------------------------------------------------------------------
# test meshes (plain numpy / triangle; nothing from collar.simplify)
# --------------------------------------------------------------------------------------------


def jittered_grid(nx: int, ny: int, rng, jitter: float = 0.3):
    """Plan points of an nx x ny unit grid, interior ones jittered; Delaunay faces (CCW)."""
    from scipy.spatial import Delaunay

    x, y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    x = x.ravel()
    y = y.ravel()
    inner = (x > 0) & (x < nx - 1) & (y > 0) & (y < ny - 1)
    x[inner] += rng.uniform(-jitter, jitter, inner.sum())
    y[inner] += rng.uniform(-jitter, jitter, inner.sum())
    f = Delaunay(np.c_[x, y]).simplices.astype(np.int64)
    return _ccw(np.c_[x, y], f)


def annulus(r_in: float, r_out: float, n_rings: int, rng, n_holes: int = 1, jitter: float = 0.25):
    """Collar-like domain: a disc of radius r_out minus n_holes discs (CDT with `triangle`).

    Returns xy (n, 2), faces (m, 3) CCW, d_n (n,) (1 on the hole borders, 0 on the outer
    border, radial in between), border (n,) bool (vertices on any border).
    """
    import triangle as tr

    pts: list[tuple[float, float]] = []
    segs: list[tuple[int, int]] = []
    holes: list[tuple[float, float]] = []
    roles: list[int] = []

    def loop(cx, cy, r, n, tag):
        base = len(pts)
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        for t in a:
            pts.append((cx + r * np.cos(t), cy + r * np.sin(t)))
            roles.append(tag)
        for i in range(n):
            segs.append((base + i, base + (i + 1) % n))
    h = 2 * np.pi * r_out / (8 * n_rings)
    loop(0.0, 0.0, r_out, int(2 * np.pi * r_out / h), 0)
    centres = [(0.0, 0.0)] if n_holes == 1 else [((-1) ** i * r_out / 2.5, 0.0) for i in range(n_holes)]
    rh = r_in if n_holes == 1 else min(r_in, r_out / 6)
    for c in centres:
        loop(c[0], c[1], rh, max(8, int(2 * np.pi * rh / h)), 1)
        holes.append(c)
    # interior points on a jittered lattice
    g = np.arange(-r_out, r_out + h, h)
    gx, gy = np.meshgrid(g, g)
    gx = gx.ravel() + rng.uniform(-jitter, jitter, gx.size) * h
    gy = gy.ravel() + rng.uniform(-jitter, jitter, gy.size) * h
    keep = np.hypot(gx, gy) < r_out - 0.5 * h
    for c in centres:
        keep &= np.hypot(gx - c[0], gy - c[1]) > rh + 0.5 * h
    P = np.concatenate([np.array(pts), np.c_[gx[keep], gy[keep]]])
    role = np.concatenate([np.array(roles, dtype=np.int64), np.full(int(keep.sum()), 2)])
    t = tr.triangulate({"vertices": P, "segments": np.array(segs), "holes": np.array(holes)}, "pQ")
    xy = t["vertices"]
    assert len(xy) == len(P), "triangle added points"
    f = t["triangles"].astype(np.int64)
    xy, f = _ccw(xy, f)
    d_out = r_out - np.hypot(xy[:, 0], xy[:, 1])
    d_in = np.min([np.hypot(xy[:, 0] - c[0], xy[:, 1] - c[1]) - rh for c in centres], axis=0)
    d_out = np.maximum(d_out, 0)
    d_in = np.maximum(d_in, 0)
    d_n = d_out / (d_out + d_in)
    d_n[role == 1] = 1.0
    d_n[role == 0] = 0.0
    return xy, f, d_n, role < 2


def _ccw(xy, f):
    a, b, c = xy[f[:, 0]], xy[f[:, 1]], xy[f[:, 2]]
    s = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    f = np.where((s < 0)[:, None], f[:, ::-1], f)
    return xy, np.ascontiguousarray(f[s != 0])
