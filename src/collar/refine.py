"""Step 4 by greedy refinement: insert the worst vertices into a CDT of the frozen ones.

Why: vertex removal (:mod:`collar.simplify`) touches every input vertex at least once; at 1 M
vertices it took 32-39 CPU s (93-108 s wall on the shared machine). Refinement starts from the
vertices that must stay and only ever triangulates the vertices it keeps, so its cost follows
the output (10 % of the input in a typical transition surface) rather than the input: 2-7.8
CPU s at 1 M where the output is 0.6-13.5 % of the input, 5-20x less than the removal from
the full surface in the same run (bench/results_simplify.md).

Recipe
------
1. **Start**: the frozen vertices (inner borders, the outer border with its LR-edge crossings,
   boundary of R, LR vertices outside the outer border -- whatever the caller freezes -- plus
   the mesh boundary and pinched vertices). Every original edge whose two ends are frozen is a
   constraint segment: the boundary of R, the borders and the LR edge pieces outside the outer
   border are original edges between frozen vertices, so the constrained segments are respected
   and the surface outside the outer border stays the LR surface bit for bit. Their CDT
   (Triangle, ``p``: no Steiner points; the holes of R removed by a flood fill from the
   original boundary) is built once; every other original vertex is located in it once (bucket
   grid) and attached to its triangle.
2. **Greedy insertion** (Garland & Heckbert; :mod:`collar._insertion`): a heap holds each
   triangle's worst point by ``|dz| / (eps + slack)``; the worst point goes in (split of its
   triangle or of the edge it lies on), Lawson flips restore the Delaunay property without
   crossing a constrained edge, and only the points of the new star are placed again and
   measured. Until no original vertex is off. Subsamples go first (:meth:`_Refiner.seed`) so
   that the insertion does not start from triangles spanning the whole domain.
3. **Exact check**: the edges of the triangles changed since the last check are walked through
   the original triangulation (:func:`collar._kernels.walk`); a crossing with an original edge
   (a, b) that breaks the bound gets the worse of a, b inserted, or (a, b) forced as an edge by
   flips when both are kept already (grids have cocircular quads whose Delaunay diagonal is not
   the original one). The density floor and the sliver angle are enforced the same way. Back
   to 2 until nothing is off: then every corner of the overlay of the result with the original
   -- original vertices, result vertices, edge crossings -- is within eps, which is the exact
   bound (both surfaces and eps are linear on every overlay cell).
4. **Removal pass**: the removal of :mod:`collar.simplify` runs on the refined surface (the
   incremental mesh and its point lists as they are), measuring against the original
   surface: it takes out what insertion put in without need -- Delaunay diagonals across ridges
   where the removal's data-dependent fans follow them. Insertion alone gives 1.4-1.5x the
   removal simplifier's faces on the Minnesota DEM (17,264 vs 12,284 at 100 k, eps 0.1); with
   the pass 0.93-0.98x (bench/results_simplify.md); a data-dependent flip rule inside the
   insertion was tried and gave more faces, not fewer (the exact check then added more). The
   pass is one scanline sweep (:meth:`_Refiner.sweep_order`) removing each vertex at once
   where the bound allows, then the lazy greedy on the vertices a neighbour's removal made
   removable (``remove_vertices(sweep=...)``): at 1 M vertices and a 10 % output it costs
   half the CPU of the cheapest-first greedy and leaves 1 % fewer faces.

Both cores (issue 14's 3 s at 1 M vertices): the exact check's walks
(:func:`collar._insertion.check_edges`), the original surface's adjacency, the removal sweep
(two halves of the plane at once, :func:`collar.simplify._sweep`) and the lazy greedy's
batches of evaluations run in numba ``prange`` loops; each gives the result of the serial
order (tests/unit/test_step4_parallel.py). At 1 M vertices, eps 0.0631 (10 % output), in the
one calmer window of a shared machine (load 3): 3.36-3.40 s wall for 4.1-4.3 CPU s, the
removal pass 0.73-0.80 s wall against 1.87 s serial; side by side with the serial code at load
2, 0.91x its wall (bench/results.md, issue 14 branch refine4). The insertion itself stays
serial: each insertion's flips may reach any triangle.

Every output vertex is an input vertex with identical coordinates (indices into the input).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import triangle as _triangle
from numpy.typing import NDArray

from collar import _insertion as ins
from collar._kernels import OriginalTIN, area2, is_orig_edge, njit, vt_csr
from collar.errors import MeshError
from collar.simplify import RemovalState, SimplifyResult, remove_vertices
from collar.tolerance import DEFAULT, Tolerance

__all__ = ["refine", "refine_levels"]


# --------------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _bucket_grid(X, Y, pts, x0, y0, h, nx, ny):
    """CSR of the points ``pts`` over an nx x ny grid of cells of size h from (x0, y0)."""
    cnt = np.zeros(nx * ny + 1, dtype=np.int64)
    cell = np.empty(pts.shape[0], dtype=np.int64)
    for i in range(pts.shape[0]):
        u = pts[i]
        cx = min(nx - 1, max(0, int((X[u] - x0) / h)))
        cy = min(ny - 1, max(0, int((Y[u] - y0) / h)))
        cell[i] = cy * nx + cx
        cnt[cell[i] + 1] += 1
    for c in range(nx * ny):
        cnt[c + 1] += cnt[c]
    fill = cnt[:-1].copy()
    order = np.empty(pts.shape[0], dtype=np.int64)
    for i in range(pts.shape[0]):
        order[fill[cell[i]]] = pts[i]
        fill[cell[i]] += 1
    return cnt, order


@njit(cache=True)
def _locate_and_measure(F, X, Y, Z, E, cnt, order, x0, y0, h, nx, ny, slack, tri_of, best, ratio, excess):
    """Locate every bucketed point in the triangles F and measure |dz| against them.

    Each point goes to the triangle where its smallest barycentric coordinate is largest (a
    point on an edge gets either neighbour: both interpolate the same values there). Writes
    tri_of, best (that coordinate, < 0 means outside every triangle), ratio = |dz| / (eps +
    slack) and excess = |dz| - eps.
    """
    for t in range(F.shape[0]):
        a = F[t, 0]
        b = F[t, 1]
        c = F[t, 2]
        ax = X[a]
        ay = Y[a]
        Bx = X[b] - ax
        By = Y[b] - ay
        Cx = X[c] - ax
        Cy = Y[c] - ay
        d = Bx * Cy - By * Cx
        ymin = min(ay, min(Y[b], Y[c]))
        ymax = max(ay, max(Y[b], Y[c]))
        j0 = max(0, int((ymin - y0) / h))
        j1 = min(ny - 1, int((ymax - y0) / h))
        for j in range(j0, j1 + 1):
            # the triangle's x-extent within this row of cells (scanline: a long thin triangle
            # visits the cells along it, not its whole bounding box)
            ylo = max(ymin, y0 + j * h)
            yhi = min(ymax, y0 + (j + 1) * h)
            lo_x = np.inf
            hi_x = -np.inf
            for e in range(3):
                pa = F[t, e]
                pb = F[t, (e + 1) % 3]
                xa = X[pa]
                ya = Y[pa]
                xb = X[pb]
                yb = Y[pb]
                if ylo <= ya <= yhi:
                    lo_x = min(lo_x, xa)
                    hi_x = max(hi_x, xa)
                if ya != yb:
                    for yy in (ylo, yhi):
                        tt = (yy - ya) / (yb - ya)
                        if 0.0 <= tt <= 1.0:
                            xx = xa + tt * (xb - xa)
                            lo_x = min(lo_x, xx)
                            hi_x = max(hi_x, xx)
            if lo_x > hi_x:
                continue
            i0 = max(0, int((lo_x - x0) / h) - 1)
            i1 = min(nx - 1, int((hi_x - x0) / h) + 1)
            for i in range(i0, i1 + 1):
                cell = j * nx + i
                for s in range(cnt[cell], cnt[cell + 1]):
                    u = order[s]
                    Ux = X[u] - ax
                    Uy = Y[u] - ay
                    w1 = (Ux * Cy - Uy * Cx) / d
                    w2 = (Bx * Uy - By * Ux) / d
                    m = min(w1, min(w2, 1.0 - w1 - w2))
                    if m > best[u]:
                        best[u] = m
                        tri_of[u] = t
                        zz = Z[a] + w1 * (Z[b] - Z[a]) + w2 * (Z[c] - Z[a])
                        dz = abs(zz - Z[u])
                        ratio[u] = dz / (E[u] + slack)
                        excess[u] = dz - E[u]


@njit(cache=True)
def _half_edge_info(F, nbr, vt_ptr, vt_idx, F0, extra_keys, n):
    """Per half-edge of F: is it an original edge, is it a constraint (original or extra)."""
    m = F.shape[0]
    orig = np.zeros((m, 3), dtype=np.bool_)
    seg = np.zeros((m, 3), dtype=np.bool_)
    for t in range(m):
        for e in range(3):
            a = F[t, e]
            b = F[t, (e + 1) % 3]
            o = nbr[t, e]
            if o >= 0 and o < t:  # the twin was done already
                for e2 in range(3):
                    if nbr[o, e2] == t:
                        orig[t, e] = orig[o, e2]
                        seg[t, e] = seg[o, e2]
                continue
            isor = is_orig_edge(a, b, vt_ptr, vt_idx, F0)
            orig[t, e] = isor
            if isor:
                seg[t, e] = True
            elif extra_keys.shape[0] > 0:
                k = min(a, b) * n + max(a, b)
                i = np.searchsorted(extra_keys, k)
                seg[t, e] = i < extra_keys.shape[0] and extra_keys[i] == k
    return orig, seg


@njit(cache=True)
def _hole_seeds(bnd_half, ptr, idx, F):
    """The triangle of F right of each original boundary half-edge (a, b): it holds (b, a)."""
    out = np.full(bnd_half.shape[0], -1, dtype=np.int64)
    for i in range(bnd_half.shape[0]):
        a = bnd_half[i, 0]
        b = bnd_half[i, 1]
        for s in range(ptr[b], ptr[b + 1]):
            t = idx[s]
            for e in range(3):
                if F[t, e] == b and F[t, (e + 1) % 3] == a:
                    out[i] = t
    return out


@njit(cache=True)
def _drop_triangles(F, nbr, drop):
    """Remove the dropped triangles, renumber the neighbours (-1 across a dropped one)."""
    m = F.shape[0]
    new = np.full(m, -1, dtype=np.int64)
    k = 0
    for t in range(m):
        if not drop[t]:
            new[t] = k
            k += 1
    F2 = np.empty((k, 3), dtype=np.int64)
    N2 = np.empty((k, 3), dtype=np.int64)
    for t in range(m):
        if drop[t]:
            continue
        for e in range(3):
            F2[new[t], e] = F[t, e]
            o = nbr[t, e]
            N2[new[t], e] = new[o] if o >= 0 else -1
    return F2, N2


@njit(cache=True)
def _boundary_half_edges(F, N):
    """The half-edges (a, b) of F with no neighbour (the mesh lies on their left)."""
    k = 0
    for t in range(F.shape[0]):
        for e in range(3):
            if N[t, e] < 0:
                k += 1
    out = np.empty((k, 2), dtype=np.int64)
    k = 0
    for t in range(F.shape[0]):
        for e in range(3):
            if N[t, e] < 0:
                out[k, 0] = F[t, e]
                out[k, 1] = F[t, (e + 1) % 3]
                k += 1
    return out


@njit(cache=True)
def _constrained(F, N, keys, n):
    """Per half-edge: on the boundary or a segment (key min * n + max in the sorted keys)."""
    C = np.zeros((F.shape[0], 3), dtype=np.bool_)
    for t in range(F.shape[0]):
        for e in range(3):
            if N[t, e] < 0:
                C[t, e] = True
            elif keys.shape[0] > 0:
                a = F[t, e]
                b = F[t, (e + 1) % 3]
                k = min(a, b) * n + max(a, b)
                i = np.searchsorted(keys, k)
                C[t, e] = i < keys.shape[0] and keys[i] == k
    return C


@njit(cache=True, inline="always")
def _is_kept_edge(F0, N0, kept, t, e):
    """Edge e of face t has both ends kept and is listed by this face alone (a border edge, or
    the face holding it as a < b)."""
    a = F0[t, e]
    b = F0[t, (e + 1) % 3]
    return kept[a] and kept[b] and (N0[t, e] < 0 or a < b)


@njit(cache=True)
def _edges_between(F0, N0, kept):
    """The original edges whose two ends are kept, each once (the frozen segments). Why not
    all edges then a mask: at 2 M faces that built 3 M edges to keep a few thousand (0.07 of
    0.13 CPU s of the refinement's set-up)."""
    cnt = 0
    for t in range(F0.shape[0]):
        for e in range(3):
            if _is_kept_edge(F0, N0, kept, t, e):
                cnt += 1
    out = np.empty((cnt, 2), dtype=np.int64)
    k = 0
    for t in range(F0.shape[0]):
        for e in range(3):
            if _is_kept_edge(F0, N0, kept, t, e):
                out[k, 0] = F0[t, e]
                out[k, 1] = F0[t, (e + 1) % 3]
                k += 1
    return out


@njit(cache=True)
def _flood_holes(nbr, seeds, seg_edge):
    """Triangles reachable from the seeds without crossing a segment edge (the holes of R)."""
    m = nbr.shape[0]
    out = np.zeros(m, dtype=np.bool_)
    stack = np.empty(m, dtype=np.int64)
    top = 0
    for s in seeds:
        if s >= 0 and not out[s]:
            out[s] = True
            stack[top] = s
            top += 1
    while top > 0:
        top -= 1
        t = stack[top]
        for j in range(3):
            if seg_edge[t, j]:
                continue
            o = nbr[t, j]
            if o >= 0 and not out[o]:
                out[o] = True
                stack[top] = o
                top += 1
    return out


# --------------------------------------------------------------------------------------------
# the refinement
# --------------------------------------------------------------------------------------------


def _in_sorted(keys: NDArray[np.int64], table: NDArray[np.int64]) -> NDArray[np.bool_]:
    if len(table) == 0:
        return np.zeros(len(keys), bool)
    pos = np.minimum(np.searchsorted(table, keys), len(table) - 1)
    return table[pos] == keys


def _grown(a: NDArray, shape: tuple[int, ...], fill: object, keep: int) -> NDArray:
    """A new array of ``shape`` and a's dtype holding a's first ``keep`` rows, the rest
    ``fill`` (left uninitialised when ``fill`` is None)."""
    out = np.empty(shape, a.dtype) if fill is None else np.full(shape, fill, a.dtype)
    if keep:
        out[:keep] = a[:keep]
    return out


#: relative tolerance of the insertion's predicates (on an edge, strictly convex flip quad)
_PREDICATE_TOL = 1e-12
#: insertions between two progress reports
_CHUNK = 50_000
#: seeding (:meth:`_Refiner.seed`): subsample step, smallest subsample, points per kept vertex
#: at which a stage hands over to the next, denser one (16: see :meth:`_Refiner.seed`)
_SEED_STEP = 16
_SEED_SMALLEST = 2048
_SEED_DENSITY = 16


class _Refiner:
    """One refinement: kept vertices, constraint segments, and the incremental CDT."""

    def __init__(self, tin: OriginalTIN, tol: Tolerance) -> None:
        self.tin = tin
        f = tin.faces
        self.kept = tin.referenced & ~tin.removable
        # constraints: the original edges between frozen vertices (borders, boundary of R, LR
        # pieces outside the outer border). Not those between inserted vertices: forcing them
        # would cost the Delaunay choice its freedom for nothing.
        self.frozen_segs = _edges_between(f, tin.N0, self.kept)
        # original boundary half-edges (a, b), mesh on the left: (b, a) seeds the hole fill
        self.bnd_half = _boundary_half_edges(f, tin.N0)
        self.extra_seg = np.zeros((0, 2), dtype=np.int64)
        self.acc = np.array([-np.inf, 0.0])  # max excess, max |dz| over the walked edges
        self.pts_all = np.flatnonzero(tin.referenced)
        self.sin_min = math.sin(math.radians(tol.sliver_angle_deg))
        # bucket grid over the referenced vertices, ~2 per cell (the one global location)
        X, Y = tin.X, tin.Y
        self.x0, self.y0 = float(X[self.pts_all].min()), float(Y[self.pts_all].min())
        w = float(X[self.pts_all].max()) - self.x0
        hgt = float(Y[self.pts_all].max()) - self.y0
        area = max(w * hgt, 1e-300)
        self.h = max(math.sqrt(2.0 * area / max(1, len(self.pts_all))), 1e-12 * tin.scale, 1e-300)
        self.nx = max(1, int(w / self.h) + 1)
        self.ny = max(1, int(hgt / self.h) + 1)
        self.orig_area2 = tin.area2_total
        self.rank = np.full(tin.n, -1, np.int64)  # insertion number of each inserted vertex
        # per-vertex arrays of the incremental mesh, reset by each build
        n = tin.n
        self.vt = np.full(n, -1, np.int64)
        self.nxt = np.full(n, -1, np.int64)
        self.tri_of = np.full(n, -1, np.int64)
        self.buf = np.empty(n, np.int64)
        self._best = np.empty(n)
        self._tri = np.full(n, -1, np.int64)
        self._scratch = np.empty(n)
        self.st = np.zeros(6, np.int64)  # the insertion kernels' counters (build() sets them)
        self.builds = 0
        self.cap = 0  # triangles the mesh arrays hold (:meth:`_reserve`)
        self.T = np.zeros((0, 3), np.int64)
        self.N = np.zeros((0, 3), np.int64)
        self.C = np.zeros((0, 3), np.bool_)
        self.ver = np.zeros(0, np.int64)
        self.dirty = np.zeros(0, np.bool_)
        self.head = np.zeros(0, np.int64)
        self.wv = np.zeros(0, np.int64)
        self.wr = np.zeros(0)
        self.stack = np.zeros(0, np.int64)
        self.star = np.zeros(0, np.int64)
        self.theta = np.zeros(0)
        self.hk = np.zeros(0)
        self.ht = np.zeros(0, np.int64)
        self.hv = np.zeros(0, np.int64)
        self.forced = 0
        self.rounds = 0

    def _reserve(self, cap: int, keep: bool = True) -> None:
        """Room for ``cap`` triangles (heap 3 * cap) in the mesh arrays, grown by half at least.

        Why: the arrays were sized for the worst case (every point inserted: 2 M triangles at
        1 M vertices) on each of the three builds, while the output has ~300 k before the
        removal pass; first-touching that memory (np.full on ~1 GB) cost 0.34 CPU s of 5.6
        at 1 M vertices, eps 0.0626. Now a build reserves what one chunk of insertions can
        use, :meth:`greedy` and :meth:`accept` grow it before inserting, and the per-vertex
        arrays are allocated once and reset per build. ``keep``: copy the contents over."""
        old = self.cap
        if cap <= old:
            return
        cap = max(cap, old + old // 2)
        hs = int(self.st[ins.HSIZE]) if keep else 0
        used = old if keep else 0
        self.T = _grown(self.T, (cap, 3), 0, used)
        self.N = _grown(self.N, (cap, 3), -1, used)
        self.C = _grown(self.C, (cap, 3), False, used)
        self.ver = _grown(self.ver, (cap,), 0, used)
        self.dirty = _grown(self.dirty, (cap,), True, used)
        self.head = _grown(self.head, (cap,), -1, used)
        self.wv = _grown(self.wv, (cap,), -1, used)
        self.wr = _grown(self.wr, (cap,), -1.0, used)
        self.stack = _grown(self.stack, (cap,), None, 0)  # scratch: no contents to keep
        self.star = _grown(self.star, (cap,), None, 0)
        self.theta = _grown(self.theta, (cap,), None, 0)
        self.hk = _grown(self.hk, (3 * cap,), None, hs)
        self.ht = _grown(self.ht, (3 * cap,), None, hs)
        self.hv = _grown(self.hv, (3 * cap,), None, hs)
        self.cap = cap

    def _room_for(self, insertions: int) -> None:
        """Grow the mesh arrays so that ``insertions`` more points fit (two triangles each)."""
        self._reserve(int(self.st[ins.NTRI]) + 2 * insertions + 16)

    def triangulate(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """CDT of the kept vertices with the segments, holes of R removed: (faces in original
        indices, adjacency across edge j = (f[j], f[j+1]))."""
        tin = self.tin
        n = tin.n
        sidx = np.flatnonzero(self.kept)
        loc = np.full(n, -1, dtype=np.int64)
        loc[sidx] = np.arange(len(sidx))
        segs = np.concatenate([self.frozen_segs, self.extra_seg])
        out = _triangle.triangulate(
            {"vertices": np.c_[tin.X[sidx], tin.Y[sidx]], "segments": loc[segs]}, "pQn"
        )
        if len(out["vertices"]) != len(sidx):
            raise MeshError(
                f"refinement: Triangle added {len(out['vertices']) - len(sidx)} Steiner points to the "
                "CDT of the kept vertices",
                hint="the transition surface must be a valid planar triangulation (no crossing edges)",
            )
        F = sidx[np.asarray(out["triangles"], dtype=np.int64)]
        tn = np.asarray(out["neighbors"], dtype=np.int64)
        nbr = np.ascontiguousarray(tn[:, [2, 0, 1]])  # Triangle: opposite vertex j; here: edge j
        ptr, idx = vt_csr(F, n)
        seeds = _hole_seeds(self.bnd_half, ptr, idx, F)
        _, seg_edge = _half_edge_info(F, nbr, tin.vt.ptr, tin.vt.idx, tin.faces, self._seg_keys(), n)
        hole = _flood_holes(nbr, seeds, seg_edge)
        F, nbr = _drop_triangles(F, nbr, hole)
        a2 = float(area2(tin.X, tin.Y, F).sum())
        if abs(a2 - self.orig_area2) > 1e-9 * abs(self.orig_area2):
            raise MeshError(
                f"refinement: the CDT of the kept vertices covers plan area {a2 / 2:.6g} instead of "
                f"{self.orig_area2 / 2:.6g}",
                hint="the boundary of the surface must be closed loops of edges between frozen vertices",
            )
        return F, nbr

    def _seg_keys(self) -> NDArray[np.int64]:
        n = self.tin.n
        s = np.sort(np.concatenate([self.frozen_segs, self.extra_seg]), axis=1)
        return np.unique(s[:, 0] * n + s[:, 1])

    def build(self, pts: NDArray[np.int64] | None = None) -> None:
        """The incremental mesh from a fresh CDT of the kept vertices: the other points (all,
        or ``pts``) located once by a bucket grid and measured, one heap entry per triangle."""
        self.builds += 1
        tin = self.tin
        n = tin.n
        F, nbr = self.triangulate()
        m = len(F)
        pts = self.pts_all if pts is None else pts
        pts = pts[~self.kept[pts]]
        self._reserve(m + 2 * min(len(pts), _CHUNK) + 16, keep=False)
        T, N, C = self.T, self.N, self.C
        T[:m] = F
        N[:m] = nbr
        N[m:] = -1
        C[:m] = _constrained(F, nbr, self._seg_keys(), n)
        C[m:] = False
        vt = self.vt
        vt.fill(-1)
        vt[F.ravel()] = np.repeat(np.arange(m), 3)
        ninserted = int(self.st[ins.NINS])
        self.st = np.zeros(6, np.int64)
        self.st[ins.NTRI] = m
        self.st[ins.NINS] = ninserted  # ranks count on across the seeding stages' rebuilds
        self.ver.fill(0)
        self.dirty.fill(True)
        self.head.fill(-1)
        self.wv.fill(-1)
        self.wr.fill(-1.0)
        self.nxt.fill(-1)
        self.tri_of.fill(-1)
        cnt, order = _bucket_grid(tin.X, tin.Y, pts, self.x0, self.y0, self.h, self.nx, self.ny)
        best = self._best
        best.fill(-np.inf)
        tri = self._tri
        scratch = self._scratch  # ratio and excess: not needed here (locate_all measures)
        _locate_and_measure(F, tin.X, tin.Y, tin.Z, tin.eps, cnt, order, self.x0, self.y0, self.h,
                            self.nx, self.ny, tin.slack, tri, best, scratch, scratch)
        lost = pts[best[pts] < -1e-9]
        if len(lost):
            raise MeshError(
                f"refinement: {len(lost)} vertices lie outside the triangulation of the kept ones "
                f"(first: {int(lost[0])})",
                hint="the surface must be one planar triangulation whose boundary is frozen",
            )
        ins.locate_all(pts, T, tin.X, tin.Y, tin.P, self.kept, tri, self.head, self.nxt,
                       self.tri_of, self.wv, self.wr, tin.slack)
        ins.init_heap(self.st, self.wv, self.wr, self.ver, self.hk, self.ht, self.hv)
        self.pts = pts

    def _mesh(self) -> tuple:
        tin = self.tin
        return (tin.X, tin.Y, tin.P, self.T, self.N, self.C, self.ver, self.vt, self.dirty,
                self.kept, self.head, self.nxt, self.buf, self.st, self.tri_of, self.wv, self.wr,
                self.stack, self.star, self.theta, tin.slack, _PREDICATE_TOL, self.hk, self.ht, self.hv, self.rank)

    def _check_error(self) -> None:
        if self.st[ins.ERR]:
            raise MeshError(f"refinement: incremental insertion failed (code {int(self.st[ins.ERR])}, "
                            "internal error)", hint="report the input; method='removal' simplifies it meanwhile")

    def seed(self) -> None:
        """Greedy insertion on subsamples first (every 16th point, every 256th, ...), so that
        the full insertion starts from a triangulation that covers the interior.

        Why: from the frozen vertices alone (a boundary, often) the first triangles span the
        whole domain, each insertion flips through many of them and relocates a large part of
        all points: the first 1000 insertions took 4.4 s of 8 at 1 M vertices (eps 0.5 m). On
        a subsample the same start costs 16x less; each stage stops when the next, 16x denser
        one has ~16 points per kept vertex (or nothing is off), and the points it inserted
        are original vertices the full insertion measures like any other.

        Why 16 and not 256 (before): the insertion's cost is mostly placing the points of
        the triangles it changes again (8.4 M placements for 124 k insertions at 1 M
        vertices, eps 0.0626, from a start at 256 points per vertex; 2.4 M from 16). Same
        run, both variants side by side (load 5-6, Minnesota DEM, eps 0.05-0.5): CPU of step 4
        0.77-0.97x at 1 M, faces -1.4 % to +1.4 % (+1.4 % at the 10 % output, still 0.97x the
        removal simplifier's)."""
        free = self.pts_all[~self.kept[self.pts_all]]
        stages = []
        step = _SEED_STEP
        while len(free) // step >= _SEED_SMALLEST:
            stages.append(step)
            step *= _SEED_STEP
        for step in reversed(stages):
            sub = free[::step]
            self.build(sub)
            target = len(free) // (step // _SEED_STEP) // _SEED_DENSITY
            self.greedy(1.0, limit=max(0, target - int(self.kept[sub].sum())))

    def greedy(self, stop: float, progress: Callable[[float], None] | None = None,
               limit: int | None = None) -> None:
        """Insert the worst point while its ratio |dz| / eps exceeds ``stop`` (at most
        ``limit`` points)."""
        top0 = None
        done = 0.0
        left = np.iinfo(np.int64).max if limit is None else limit
        while left > 0:
            chunk = min(_CHUNK, left)
            self._room_for(chunk)
            k = ins.greedy(stop, *self._mesh(), chunk)
            left -= k
            self._check_error()
            if k < chunk:
                return
            if progress is not None and self.st[ins.HSIZE] > 0:
                top = max(float(self.hk[0]), stop * 1.0001)
                top0 = top0 or top * 2.0
                done = max(done, 1.0 - math.log(top / stop) / math.log(top0 / stop))
                progress(done)

    def accept(self) -> bool:
        """One exact check of the changed triangles, its fixes applied; False when clean."""
        tin = self.tin
        self.rounds += 1
        cap = 4 * int(self.st[ins.NTRI]) + 8
        fix = np.empty(cap, np.int64)
        segs = np.empty((cap, 2), np.int64)
        ni, ns = ins.check_edges(tin.X, tin.Y, tin.Z, tin.eps, tin.P, tin.faces, tin.N0, tin.vt.ptr,
                                 tin.vt.idx, tin.maxsteps, self.T, self.N, self.dirty, self.st, self.kept,
                                 self.tri_of, self.wr, tin.slack, self.sin_min, tin.use_floor, tin.floor,
                                 self.wv, fix, segs, self.acc)
        if ni < 0:
            t = -1 - ni
            raise MeshError(
                f"refinement: an edge of triangle {tuple(int(v) for v in self.T[t])} of the refined surface "
                "cannot be traced through the original one",
                hint="the surface must be one planar triangulation of its domain (method='removal' may cope)",
            )
        if ni == 0 and ns == 0:
            return False
        if ni:
            w = np.unique(fix[:ni])
            self._room_for(len(w))
            ins.insert_many(w, *self._mesh())
        if ns:
            s = np.unique(segs[:ns], axis=0)
            t = self.tin
            bad = ins.force_many(s, t.X, t.Y, self.T, self.N, self.C, self.ver, self.vt, self.dirty, self.st,
                                 self.head, self.nxt, self.buf, self.kept, self.tri_of, self.wv, self.wr,
                                 t.P, t.slack, self.hk, self.ht, self.hv, _PREDICATE_TOL)
            # kept as segments: a later rebuild keeps them
            self.extra_seg = np.concatenate([self.extra_seg, s])
            self.forced += len(s)
            if bad.any():  # the flips could not make it (rare): the CDT is rebuilt with them
                self.build()
        self._check_error()
        return True

    def run(self, progress: Callable[[float], None] | None = None) -> NDArray[np.int64]:
        """Greedy insertion, then exact checks with their fixes until clean: the triangles."""
        self.seed()
        self.build()
        report = progress or (lambda f: None)
        self.greedy(1.0, lambda f: report(0.9 * f))
        while self.accept():
            self.greedy(1.0)
        return self.faces()

    def sweep_order(self) -> NDArray[np.int64]:
        """The inserted vertices in scanline order (rows of the bucket grid, then x), the order
        the removal pass visits them. Why a spatial order: each removal changes its neighbours'
        stars, and a neighbour visited next sees the change at once. Measured on the Minnesota
        DEM (18 patches of 3.6-40 k vertices, eps 0.05-0.2): row order 0.5-1.2 % fewer faces
        than the cheapest-first greedy in 12 of 18, reverse insertion order worse in 14 of 18."""
        tin = self.tin
        v = np.flatnonzero(self.rank >= 0)
        row = np.floor((tin.Y[v] - self.y0) / self.h)
        return v[np.lexsort((tin.X[v], row))]

    def faces(self) -> NDArray[np.int64]:
        return self.T[: int(self.st[ins.NTRI])].copy()

    def vertex_error(self) -> tuple[float, float]:
        t = self.tin
        mx, md = ins.worst_points(self.pts, self.kept, self.tri_of, t.X, t.Y, t.P, self.T, t.slack)
        return float(mx), float(md)


@njit(cache=True)
def _in_vertex_order(T, N, head, vt):
    """The triangles renumbered by their smallest vertex (neighbours, point lists and ``vt``
    follow): the insertion appended them in no spatial order, and the removal pass visits the
    stars in scanline order, reading their triangles. At 1 M vertices, eps 0.063, the pass
    took 1.44-1.48 against 1.46-1.58 CPU s (side by side, load 6), the same faces."""
    m = T.shape[0]
    key = np.empty(m, dtype=np.int64)
    for t in range(m):
        key[t] = min(T[t, 0], min(T[t, 1], T[t, 2]))
    perm = np.argsort(key, kind="mergesort")
    inv = np.empty(m, dtype=np.int64)
    for i in range(m):
        inv[perm[i]] = i
    T2 = np.empty((m, 3), dtype=np.int64)
    N2 = np.empty((m, 3), dtype=np.int64)
    h2 = np.empty(m, dtype=np.int64)
    for i in range(m):
        t = perm[i]
        h2[i] = head[t]
        for e in range(3):
            T2[i, e] = T[t, e]
            o = N[t, e]
            N2[i, e] = inv[o] if o >= 0 else -1
    for v in range(vt.shape[0]):
        if vt[v] >= 0:
            vt[v] = inv[vt[v]]
    return T2, N2, h2


def warm_up_insertion() -> None:
    """Compile (or load) the kernels of the exact check's fixes, which a tiny surface may never
    call: inserting a given list of points and forcing segments (empty lists suffice)."""
    g = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 0.0], [0.5, 0.4, 0.3]])
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], np.int64)
    tin = OriginalTIN(g, f, np.zeros(5), np.zeros(5, bool))
    r = _Refiner(tin, DEFAULT)
    r.build()
    ins.insert_many(np.zeros(0, np.int64), *r._mesh())
    t = tin
    ins.force_many(np.zeros((0, 2), np.int64), t.X, t.Y, r.T, r.N, r.C, r.ver, r.vt, r.dirty, r.st, r.head,
                   r.nxt, r.buf, r.kept, r.tri_of, r.wv, r.wr, t.P, t.slack, r.hk, r.ht, r.hv, _PREDICATE_TOL)


def refine(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    eps: NDArray[np.float64],
    frozen: NDArray[np.bool_],
    *,
    density_floor: NDArray[np.float64] | None = None,
    progress: Callable[[float], None] | None = None,
    tol: Tolerance = DEFAULT,
    removal_pass: bool = True,
) -> SimplifyResult:
    """Greedy insertion with the exact vertical bound; see the module.

    Same parameters and result as :func:`collar.simplify.simplify`. ``removal_pass=True``
    runs the greedy removal of :mod:`collar.simplify` on the refined surface afterwards
    (fewer faces, much slower: bench/results_simplify.md). ``stats`` adds ``builds`` (CDTs
    built by Triangle), ``rounds`` (exact checks), ``refined_vertices``, ``seconds_refine``
    and ``seconds_removal``.
    """
    t0 = time.perf_counter()
    tin = OriginalTIN(vertices, faces, eps, frozen, density_floor)
    if tin.m == 0:
        return SimplifyResult(np.zeros(tin.n, bool), tin.faces.copy(), 0, {"max_excess": 0.0, "method": "refine"})
    r = _Refiner(tin, tol)
    report = progress or (lambda f: None)
    F = r.run(lambda f: report((0.7 if removal_pass else 1.0) * f))
    t1 = time.perf_counter()
    vx, vd = r.vertex_error()
    max_ex = max(vx, float(r.acc[0]))
    max_dz = max(vd, float(r.acc[1]))
    refined = int(r.kept.sum())
    keep = r.kept.copy()
    if removal_pass:
        m = len(F)  # the incremental mesh is the removal's state, its triangles renumbered
        CF, CN, head = _in_vertex_order(r.T[:m], r.N[:m], r.head[:m], r.vt)
        state = RemovalState(CF, CN, r.vt, keep, head, r.nxt)
        order = r.sweep_order()
        res = remove_vertices(tin, state, progress=lambda f: report(0.7 + 0.3 * f), tol=tol, sweep=order)
        keep, F = res.keep, res.faces
        max_ex = max(max_ex, res.stats["max_excess"])
        max_dz = max(max_dz, res.stats["max_abs_dz"])
    report(1.0)
    stats = {
        "method": "refine",
        "max_excess": max_ex,
        "max_abs_dz": max_dz,
        "slack": tin.slack,
        "builds": r.builds,
        "rounds": r.rounds,
        "refined_vertices": refined,
        "constraint_edges_added": int(len(r.extra_seg)),
        "frozen": int(np.count_nonzero(tin.referenced & ~tin.removable)),
        "unreferenced": int(np.count_nonzero(~tin.referenced)),
        "removable": int(tin.removable.sum()),
        "seconds": time.perf_counter() - t0,
        "seconds_refine": t1 - t0,
        "seconds_removal": time.perf_counter() - t1,
    }
    removed = int(np.count_nonzero(tin.referenced & ~keep))
    return SimplifyResult(keep=keep, faces=np.ascontiguousarray(F, dtype=np.int64), removed=removed, stats=stats)


def refine_levels(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    eps_unit: NDArray[np.float64],
    frozen: NDArray[np.bool_],
    levels: NDArray[np.float64],
    *,
    max_fraction: float = 0.5,
    tol: Tolerance = DEFAULT,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """The simplification curve in one greedy insertion: faces and vertices at each eps level.

    ``eps = eps_unit * level``. The greedy order does not depend on the level (the ratio
    ``|dz| / (eps_unit * level)`` scales with 1 / level), so one insertion against the smallest
    positive level, stopped at each level from the largest down, gives every level's
    vertex-bound surface: the count at a level is that of the greedy insertion stopped there.
    Counts are before the exact edge check of :func:`refine` (which adds a few vertices:
    bench/results_simplify.md). The sweep stops after the first level whose output exceeds
    ``max_fraction`` of the input vertices (issue 14 allows raising the smallest eps to where
    the output is 50 % of the input).

    Returns (levels done, increasing; n_faces; n_vertices).
    """
    lv = np.sort(np.asarray(levels, dtype=np.float64))[::-1]
    unit = np.asarray(eps_unit, dtype=np.float64)
    positive = lv[lv > 0]
    lmin = float(positive[-1]) if len(positive) else 1.0
    tin = OriginalTIN(vertices, faces, unit * lmin, frozen)
    done_e: list[float] = []
    nf: list[int] = []
    nv: list[int] = []
    if tin.m == 0:
        return np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64)
    r = _Refiner(tin, tol)
    r.seed()
    r.build()
    n_ref = int(tin.referenced.sum())
    for e in lv.tolist():
        if e == 0.0:  # eps 0: the unsimplified surface (exactly coplanar vertices not counted)
            done_e.append(e)
            nf.append(tin.m)
            nv.append(n_ref)
            break
        r.greedy(e / lmin)
        done_e.append(e)
        nf.append(int(r.st[ins.NTRI]))
        nv.append(int(r.kept.sum()))
        if nv[-1] > max_fraction * n_ref:
            break
    return np.array(done_e[::-1]), np.array(nf[::-1], np.int64), np.array(nv[::-1], np.int64)
