"""TIN kernels shared by step 4 (:mod:`collar.simplify`, :mod:`collar.refine`) and the
``lr-irregularity`` strategy (:mod:`collar.epsilon`): one-rings, star retriangulation, straight
walks through a triangulation, adjacency and the vertex-to-triangle index.

A private module: the names are public here so that the three users import them without
reaching into each other's internals. Kernels are compiled with numba when it is installed
(``cache=True``: the machine code is kept under ``NUMBA_CACHE_DIR`` or next to this file, see
:mod:`collar.jit`)
without numba the same code runs as plain Python.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from collar.errors import MeshError
from collar.jit import HAVE_NUMBA, PARALLEL_LOCK, njit, prange

__all__ = [
    "HAVE_NUMBA", "njit", "KMAX", "FANMAX", "orient", "area2", "is_sliver", "edge_length", "ring", "ear_clip", "fan", "walk",
    "adjacency", "vt_csr", "ring_lengths", "VertexTriangles", "vertex_triangles",
]

#: largest star (one-ring) a removal considers; bigger stars are left alone
KMAX = 1024
#: stars up to this size also try every fan when the Delaunay-like choice fails
FANMAX = 12


@njit(cache=True, inline="always")
def orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True)
def ring(v, CF, CN, vtri, ring_v, ring_t, ring_i, kmax):
    """Ordered CCW one-ring of interior vertex v: polygon vertices, triangles, v's local index.

    Returns k, or -1 if the ring is open (boundary) or too large.
    """
    t0 = vtri[v]
    if t0 < 0:
        return -1
    t = t0
    k = 0
    while True:
        if k >= kmax:
            return -1
        i = 0
        if CF[t, 1] == v:
            i = 1
        elif CF[t, 2] == v:
            i = 2
        ring_v[k] = CF[t, (i + 1) % 3]
        ring_t[k] = t
        ring_i[k] = i
        k += 1
        t = CN[t, (i + 2) % 3]  # across edge (c, v): next triangle CCW around v
        if t < 0:
            return -1
        if t == t0:
            return k


@njit(cache=True)
def area2(X, Y, F):
    """Twice the signed plan area of each triangle of F (positive: counter-clockwise).

    A kernel rather than numpy: the fancy indexing of six coordinate arrays cost 0.5 s at 2 M
    triangles (bench/results_simplify.md, loaded machine); one pass costs 0.02 s."""
    out = np.empty(F.shape[0])
    for t in range(F.shape[0]):
        a = F[t, 0]
        b = F[t, 1]
        c = F[t, 2]
        out[t] = (X[b] - X[a]) * (Y[c] - Y[a]) - (Y[b] - Y[a]) * (X[c] - X[a])
    return out


@njit(cache=True)
def edge_length(ax, ay, bx, by):
    """Plan length of the edge a-b."""
    return math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)


@njit(cache=True)
def is_sliver(ax, ay, bx, by, cx, cy, d2, sin_min):
    """True when the CCW triangle abc (twice its area ``d2``) has its smallest angle below
    asin(sin_min): 2·area = product of the two edges at the smallest angle × its sine, and the
    smallest angle lies between the two longest edges."""
    lab = edge_length(ax, ay, bx, by)
    lbc = edge_length(bx, by, cx, cy)
    lca = edge_length(cx, cy, ax, ay)
    smallest = min(lab, min(lbc, lca))
    return d2 < sin_min * (lab * lbc * lca / smallest)


@njit(cache=True)
def ear_clip(k, px, py, vx, vy, sin_min, use_floor, fl, tris, diag, prv, nxt):
    """Long because the ear search, its validity tests (convex, empty, sliver, floor) and the
    polygon's linked-list update share prv/nxt in one numba loop: a helper per test would be
    called per candidate ear with most of the arguments.

    Triangulate the CCW star polygon (px, py)[:k] by ear clipping.

    Ear choice: smallest power of the removed point (vx, vy) with respect to the ear's
    circumcircle (Devillers' Delaunay-removal rule), among ears that are convex, contain no
    other polygon vertex (closed test), are not slivers (min angle sine >= sin_min) and whose
    new diagonal respects the density floor. Writes tris (k-2, 3) and diag (k-3, 2) as
    polygon-local indices
    returns k - 2, or -1 if no valid ear exists.
    """
    for i in range(k):
        prv[i] = (i - 1) % k
        nxt[i] = (i + 1) % k
    remaining = k
    nt = 0
    start = 0
    while remaining > 3:
        best = -1
        bestscore = np.inf
        i = start
        for _ in range(remaining):
            a = prv[i]
            c = nxt[i]
            ax = px[a]
            ay = py[a]
            bx = px[i]
            by = py[i]
            cx = px[c]
            cy = py[c]
            d2 = orient(ax, ay, bx, by, cx, cy)
            if d2 > 0.0:
                ok = True
                # sliver guard: sin(min angle) = 2A / (product of the two longer sides)
                if is_sliver(ax, ay, bx, by, cx, cy, d2, sin_min):
                    ok = False
                if ok and use_floor:
                    if edge_length(ax, ay, cx, cy) > max(fl[a], fl[c]):
                        ok = False
                if ok:
                    j = nxt[c]
                    while j != a:
                        qx = px[j]
                        qy = py[j]
                        if (orient(ax, ay, bx, by, qx, qy) >= 0.0
                                and orient(bx, by, cx, cy, qx, qy) >= 0.0
                                and orient(cx, cy, ax, ay, qx, qy) >= 0.0):
                            ok = False
                            break
                        j = nxt[j]
                if ok:
                    # power of v wrt circumcircle(a, b, c) = -incircle / orient
                    adx = ax - vx
                    ady = ay - vy
                    bdx = bx - vx
                    bdy = by - vy
                    cdx = cx - vx
                    cdy = cy - vy
                    inc = ((adx * adx + ady * ady) * (bdx * cdy - cdx * bdy)
                           - (bdx * bdx + bdy * bdy) * (adx * cdy - cdx * ady)
                           + (cdx * cdx + cdy * cdy) * (adx * bdy - bdx * ady))
                    score = -inc / d2
                    if score < bestscore:
                        bestscore = score
                        best = i
            i = nxt[i]
        if best < 0:
            return -1
        a = prv[best]
        c = nxt[best]
        tris[nt, 0] = a
        tris[nt, 1] = best
        tris[nt, 2] = c
        diag[nt, 0] = a
        diag[nt, 1] = c
        nt += 1
        nxt[a] = c
        prv[c] = a
        start = c
        remaining -= 1
    # the last triangle: only its shape needs checking
    b = start
    a = prv[b]
    c = nxt[b]
    ax = px[a]
    ay = py[a]
    bx = px[b]
    by = py[b]
    cx = px[c]
    cy = py[c]
    d2 = orient(ax, ay, bx, by, cx, cy)
    if not d2 > 0.0:
        return -1
    if is_sliver(ax, ay, bx, by, cx, cy, d2, sin_min):
        return -1
    tris[nt, 0] = a
    tris[nt, 1] = b
    tris[nt, 2] = c
    nt += 1
    return nt


@njit(cache=True)
def walk(p, q, X, Y, Z, E, P, F0, N0, vt_ptr, vt_idx, slack, maxsteps, out, hit):
    """Long because the walk's state (current edge, its ends' signed distances to the line,
    the step count) runs through both phases -- leaving a vertex, crossing edges -- in one
    numba loop on the hottest path of step 4 (every new edge of every exact test); split, each
    phase would take and return that state per crossing.

    Trace the segment p->q (original vertices) through the original triangulation.

    Evaluates ``|dz| - eps`` at every crossing with an original edge and at every original
    vertex on the segment. out[0] = max excess, out[1] = max ratio, out[2] = max |dz|.
    Returns False on excess > slack or on any walk failure (conservative). ``hit`` (4 int64)
    says where: hit[0:2] = the original edge (R, L) whose crossing broke the bound, or (w, -1)
    for an original vertex w on the segment, (-1, -1) for a walk failure; hit[2:4] = the
    crossed original edge nearest the segment's midpoint (-1 if none was crossed).
    """
    hit[0] = -1
    hit[1] = -1
    hit[2] = -1
    hit[3] = -1
    best_mid = np.inf
    px = X[p]
    py = Y[p]
    zp = Z[p]
    dx = X[q] - px
    dy = Y[q] - py
    dz = Z[q] - zp
    L2 = dx * dx + dy * dy
    if L2 <= 0.0:
        return False
    cur = p
    steps = 0
    while cur != q:
        # at an original vertex on the line: find where the segment leaves it
        found = 0
        R = -1
        Lv = -1
        tri = -1
        nxtv = -1
        cx0 = X[cur]
        cy0 = Y[cur]
        for s in range(vt_ptr[cur], vt_ptr[cur + 1]):
            t = vt_idx[s]
            i = 0
            if F0[t, 1] == cur:
                i = 1
            elif F0[t, 2] == cur:
                i = 2
            x = F0[t, (i + 1) % 3]
            y = F0[t, (i + 2) % 3]
            sx = dx * (Y[x] - py) - dy * (X[x] - px)
            sy = dx * (Y[y] - py) - dy * (X[y] - px)
            if sx == 0.0 and (X[x] - cx0) * dx + (Y[x] - cy0) * dy > 0.0:
                found = 2
                nxtv = x
                break
            if sy == 0.0 and (X[y] - cx0) * dx + (Y[y] - cy0) * dy > 0.0:
                found = 2
                nxtv = y
                break
            if sx < 0.0 and sy > 0.0:
                found = 1
                R = x
                Lv = y
                tri = t
                break
        if found == 0:
            return False
        if found == 2:
            w = nxtv
        else:
            w = -1
            # signed distances of the current edge's ends to the line (carried along: each
            # vertex is classified once, which keeps the walk consistent)
            sR = dx * (P[R, 1] - py) - dy * (P[R, 0] - px)
            sL = dx * (P[Lv, 1] - py) - dy * (P[Lv, 0] - px)
            while True:
                steps += 1
                if steps > maxsteps:
                    return False
                # crossing of the line with original edge R -> Lv
                tt = sR / (sR - sL)
                xR = P[R, 0]
                yR = P[R, 1]
                ix = xR + tt * (P[Lv, 0] - xR)
                iy = yR + tt * (P[Lv, 1] - yR)
                ss = ((ix - px) * dx + (iy - py) * dy) / L2
                if ss < 0.0:
                    ss = 0.0
                elif ss > 1.0:
                    ss = 1.0
                z0 = P[R, 2] + tt * (P[Lv, 2] - P[R, 2])
                e0 = P[R, 3] + tt * (P[Lv, 3] - P[R, 3])
                d = abs(zp + ss * dz - z0)
                ex = d - e0
                if abs(ss - 0.5) < best_mid:
                    best_mid = abs(ss - 0.5)
                    hit[2] = R
                    hit[3] = Lv
                if ex > slack:
                    hit[0] = R
                    hit[1] = Lv
                    return False
                if ex > out[0]:
                    out[0] = ex
                r = d / (e0 + slack)
                if r > out[1]:
                    out[1] = r
                if d > out[2]:
                    out[2] = d
                # step into the triangle across R -> Lv
                j = 0
                if F0[tri, 1] == R:
                    j = 1
                elif F0[tri, 2] == R:
                    j = 2
                nt = N0[tri, j]
                if nt < 0:
                    return False
                o = F0[nt, 0]
                if o == R or o == Lv:
                    o = F0[nt, 1]
                    if o == R or o == Lv:
                        o = F0[nt, 2]
                so = dx * (P[o, 1] - py) - dy * (P[o, 0] - px)
                tri = nt
                if so == 0.0:
                    w = o
                    break
                elif so > 0.0:
                    Lv = o
                    sL = so
                else:
                    R = o
                    sR = so
        # original vertex w on the segment
        if w != q:
            ss = ((X[w] - px) * dx + (Y[w] - py) * dy) / L2
            if ss <= 0.0 or ss >= 1.0:
                return False  # not progressing: numerically inconsistent, refuse
            d = abs(zp + ss * dz - Z[w])
            ex = d - E[w]
            if ex > slack:
                hit[0] = w
                return False
            if ex > out[0]:
                out[0] = ex
            r = d / (E[w] + slack)
            if r > out[1]:
                out[1] = r
            if d > out[2]:
                out[2] = d
        steps += 1
        if steps > maxsteps:
            return False
        cur = w
    return True


@njit(cache=True)
def fan(k, apex, px, py, sin_min, use_floor, fl, tris, diag):
    """Fan triangulation of the star polygon from `apex`; False if a triangle is invalid."""
    for j in range(k - 2):
        a = apex
        b = (apex + 1 + j) % k
        c = (apex + 2 + j) % k
        ax = px[a]
        ay = py[a]
        bx = px[b]
        by = py[b]
        cx = px[c]
        cy = py[c]
        d2 = orient(ax, ay, bx, by, cx, cy)
        if not d2 > 0.0:
            return False
        if is_sliver(ax, ay, bx, by, cx, cy, d2, sin_min):
            return False
        if use_floor and j < k - 3 and edge_length(ax, ay, cx, cy) > max(fl[a], fl[c]):
            return False
        tris[j, 0] = a
        tris[j, 1] = b
        tris[j, 2] = c
        if j < k - 3:
            diag[j, 0] = a
            diag[j, 1] = c
    return True


@njit(cache=True)
def vt_csr(faces, n):
    """Vertex -> incident triangles as CSR (ptr, idx), by counting: linear, no sort."""
    m = faces.shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for t in range(m):
        for e in range(3):
            ptr[faces[t, e] + 1] += 1
    for v in range(n):
        ptr[v + 1] += ptr[v]
    fill = ptr[:-1].copy()
    idx = np.empty(3 * m, dtype=np.int64)
    for t in range(m):
        for e in range(3):
            v = faces[t, e]
            idx[fill[v]] = t
            fill[v] += 1
    return ptr, idx


@njit(cache=True)
def is_orig_edge(p, q, vt_ptr, vt_idx, F0):
    """Whether (p, q) is an edge of the original surface F0, through p's triangles in CSR form."""
    for s in range(vt_ptr[p], vt_ptr[p + 1]):
        t = vt_idx[s]
        if F0[t, 0] == q or F0[t, 1] == q or F0[t, 2] == q:
            return True
    return False


@njit(cache=True, parallel=True)
def _adjacency_csr(faces, ptr, idx):
    """Neighbour across each edge from the vertex-triangle CSR, and the triangles that repeat a
    directed edge of another (inconsistent orientation). Triangles in blocks of 4096 over the
    cores: each block writes its own rows (0.13 CPU s at 2 M faces, the largest part of the
    original surface's set-up in step 4)."""
    m = faces.shape[0]
    nbr = np.full((m, 3), -1, dtype=np.int64)
    bad = np.zeros(m, dtype=np.bool_)
    nb = (m + 4095) // 4096
    for blk in prange(nb):
        for t in range(blk * 4096, min(m, (blk + 1) * 4096)):
            for e in range(3):
                a = faces[t, e]
                b = faces[t, (e + 1) % 3]
                for s in range(ptr[b], ptr[b + 1]):
                    o = idx[s]
                    if o == t:
                        continue
                    for e2 in range(3):
                        if faces[o, e2] == a and faces[o, (e2 + 1) % 3] == b:
                            bad[t] = True
                        if faces[o, e2] == b and faces[o, (e2 + 1) % 3] == a:
                            nbr[t, e] = o
    return nbr, bad


@njit(cache=True)
def _boundary_vertices(faces, nbr, n):
    boundary = np.zeros(n, dtype=np.bool_)
    for t in range(faces.shape[0]):
        for e in range(3):
            if nbr[t, e] < 0:
                boundary[faces[t, e]] = True
                boundary[faces[t, (e + 1) % 3]] = True
    return boundary


def adjacency(faces: NDArray[np.int64], n: int,
              csr: tuple[NDArray[np.int64], NDArray[np.int64]] | None = None) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Triangle adjacency (m, 3) across edge j = (f[j], f[j+1]) and a boundary-vertex mask.

    ``csr``: the vertex-to-triangle index (ptr, idx) of ``faces`` when the caller has it
    (0.09 s at 2 M faces not spent twice). Raises MeshError for an edge used twice in the same
    direction (inconsistent orientation or a non-manifold edge).
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    ptr, idx = vt_csr(faces, n) if csr is None else csr
    with PARALLEL_LOCK:
        nbr, bad = _adjacency_csr(faces, ptr, idx)
    if bad.any():
        raise MeshError(
            "an edge is used twice in the same direction: faces are not consistently oriented "
            f"or the surface is not a manifold (face {int(np.flatnonzero(bad)[-1])})",
            hint="the transition surface must be a 2.5D manifold triangulation, CCW in plan",
        )
    return nbr, _boundary_vertices(faces, nbr, n)


@njit(cache=True)
def ring_lengths(faces, N0, vtri, counts):
    """Length of the closed fan found by rotating around each interior vertex (-1 if open)."""
    n = vtri.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    for v in range(n):
        t0 = vtri[v]
        if t0 < 0:
            continue
        t = t0
        k = 0
        while True:
            i = 0
            if faces[t, 1] == v:
                i = 1
            elif faces[t, 2] == v:
                i = 2
            k += 1
            t = N0[t, (i + 2) % 3]
            if t < 0:
                k = -1
                break
            if t == t0 or k > counts[v]:
                break
        out[v] = k
    return out


class VertexTriangles:
    """Vertex -> incident triangles of a triangulation, built once (CSR) plus one incident
    triangle per vertex (``first``, -1 for an unreferenced vertex) and the incidence counts."""

    __slots__ = ("ptr", "idx", "first", "counts")

    def __init__(self, faces: NDArray[np.int64], n: int) -> None:
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        self.ptr, self.idx = vt_csr(faces, n)
        self.counts = np.diff(self.ptr)
        self.first = np.where(self.counts > 0, self.idx[np.minimum(self.ptr[:-1], max(0, len(self.idx) - 1))], -1)


def vertex_triangles(faces: NDArray[np.int64], n: int) -> VertexTriangles:
    """The vertex-to-triangle index of ``faces`` over ``n`` vertices (see :class:`VertexTriangles`)."""
    return VertexTriangles(faces, n)


class OriginalTIN:
    """The unsimplified surface prepared once for the exact error test of step 4.

    Validates the arrays (clear errors for bad input), works in a local origin (georeferenced
    decimals stay out of the arithmetic), and holds what both simplifiers walk: adjacency,
    boundary mask, the vertex-to-triangle index, ``P`` = (x, y, z, eps) side by side (one cache
    line per point instead of four), the acceptance ``slack = 1e-12 * scale`` and the vertices
    that can go (``removable``: referenced, not frozen, not on the boundary, not pinched).
    """

    def __init__(self, vertices, faces, eps, frozen, density_floor=None) -> None:
        from collar.errors import InputError
        from collar.mesh import validate_arrays

        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        validate_arrays(vertices, faces)
        n = len(vertices)
        eps = np.ascontiguousarray(eps, dtype=np.float64)
        frozen = np.ascontiguousarray(frozen, dtype=bool)
        if eps.shape != (n,):
            raise InputError(f"eps must have shape ({n},), got {eps.shape}")
        if frozen.shape != (n,):
            raise InputError(f"frozen must have shape ({n},), got {frozen.shape}")
        if not np.all(np.isfinite(eps)) or np.any(eps < 0):
            raise InputError("eps must be finite and >= 0 at every vertex")
        self.use_floor = density_floor is not None
        if density_floor is not None:
            floor = np.ascontiguousarray(density_floor, dtype=np.float64)
            if floor.shape != (n,):
                raise InputError(f"density_floor must have shape ({n},), got {floor.shape}")
            self.floor = floor
        else:
            self.floor = np.zeros(1)
        self.vertices, self.faces, self.eps, self.n, self.m = vertices, faces, eps, n, len(faces)
        if self.m == 0:
            self.removable = np.zeros(n, bool)
            self.referenced = np.zeros(n, bool)
            return
        lo = vertices.min(axis=0)
        hi = vertices.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.X = vertices[:, 0] - self.centre[0]
        self.Y = vertices[:, 1] - self.centre[1]
        self.Z = vertices[:, 2] - self.centre[2]
        a2 = area2(self.X, self.Y, faces)  # in the local origin: georeferenced decimals kept
        if np.any(~(a2 > 0)):
            bad = np.flatnonzero(~(a2 > 0))
            raise MeshError(
                f"{len(bad)} faces are clockwise or degenerate in plan (first: face {int(bad[0])})",
                hint="simplification needs a height field: CCW, non-degenerate triangles in plan",
            )
        self.area2_total = float(a2.sum())
        self.P = np.ascontiguousarray(np.stack([self.X, self.Y, self.Z, eps], axis=1))
        self.scale = max(1.0, float(np.max(hi[:2] - lo[:2])), float(hi[2] - lo[2]))
        self.slack = 1e-12 * self.scale
        self.vt = vertex_triangles(faces, n)
        self.N0, self.boundary = adjacency(faces, n, (self.vt.ptr, self.vt.idx))
        self.referenced = self.vt.counts > 0
        # interior vertices whose star is not one closed fan ("pinched") are frozen as well
        rl = ring_lengths(faces, self.N0, self.vt.first, self.vt.counts)
        pinched = self.referenced & ~self.boundary & (rl != self.vt.counts)
        self.removable = self.referenced & ~self.boundary & ~frozen & ~pinched
        self.maxsteps = 4 * self.m + 16

    def set_eps(self, eps) -> None:
        """Another tolerance field on the same surface (the curve's levels reuse the rest)."""
        eps = np.ascontiguousarray(eps, dtype=np.float64)
        if eps.shape != (self.n,) or not np.all(np.isfinite(eps)) or np.any(eps < 0):
            from collar.errors import InputError

            raise InputError(f"eps must be finite, >= 0 and of shape ({self.n},)")
        self.eps = eps
        if self.m:
            self.P[:, 3] = eps
