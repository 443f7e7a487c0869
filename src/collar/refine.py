"""Step 4 by greedy refinement: insert the worst vertices into a CDT of the frozen ones.

Why: vertex removal (:mod:`collar.simplify`) touches every input vertex at least once and its
holes grow with the output's coarseness; at 1 M vertices it removes ~30 k vertices/s (issue
14: 28-33 s). Refinement starts from the vertices that must stay and only ever triangulates
the vertices it keeps, so its cost follows the output (10 % of the input in a typical
transition surface) rather than the input.

Recipe
------
1. **Start**: the frozen vertices (inner borders, outer border with its LR-edge crossings,
   boundary of R, LR vertices outside the outer border -- whatever the caller freezes -- plus
   the mesh boundary and pinched vertices). Every original edge whose two ends are frozen is a
   constraint segment: the boundary of R, the borders and the LR edge pieces outside the outer
   border are original edges between frozen vertices, so the constrained segments are respected
   and the surface outside the outer border stays the LR surface bit for bit.
2. **Pass**: the constrained Delaunay triangulation (Triangle, ``p``: no Steiner points
the
   holes of R are removed by a flood fill from the original boundary) of the kept vertices
   every original vertex not kept is located in it (bucket grid, largest smallest barycentric
   coordinate) and its ratio ``|dz| / eps`` measured.
3. **Insert**: in every triangle holding a vertex with ``|dz| - eps > slack``, its worst vertex
   (the batched form of Garland & Heckbert's greedy insertion). When no vertex is off, the
   result's new edges are walked through the original triangulation (the exact test of
   :func:`collar._kernels.walk`): an edge whose crossing with an original edge (a, b) breaks
   the bound gets the worse of a, b inserted, or (a, b) as a constraint when both are kept
   already (the original triangulation is not always the Delaunay one of its vertices: grids
   have cocircular quads). The density floor and the sliver angle are enforced the same way.
   Repeat from 2 until nothing is off: then every corner of the overlay of the result with the
   original -- original vertices, result vertices, edge crossings -- is within eps, which is
   the exact bound (both surfaces and eps are linear on every overlay cell).
4. **Removal pass**: the greedy removal of :mod:`collar.simplify` runs on the refined surface
   with the original vertices attached to the triangles holding them, measuring against the
   original surface: it takes out what batched insertion put in without need (Delaunay
   diagonals across ridges, batch overshoot), so the face count at equal error is no worse
   than removal from the full surface, at a fraction of its cost.

Every output vertex is an input vertex with identical coordinates (indices into the input).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import triangle as _triangle
from numpy.typing import NDArray

from collar._kernels import OriginalTIN, njit, vt_csr, walk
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
def _worst_per_triangle(pts, tri_of, best, ratio, excess, slack, ntri, outside_tol):
    """Per triangle, its worst point breaking the bound (-1 if none); points located nowhere
    count as breaking it (conservative: they get inserted)."""
    worst = np.full(ntri, -1, dtype=np.int64)
    wr = np.full(ntri, -1.0)
    lost = np.zeros(0, dtype=np.int64)
    nlost = 0
    for i in range(pts.shape[0]):
        u = pts[i]
        if best[u] < -outside_tol:
            nlost += 1
            continue
        if excess[u] > slack:
            t = tri_of[u]
            if ratio[u] > wr[t]:
                wr[t] = ratio[u]
                worst[t] = u
    if nlost:
        lost = np.empty(nlost, dtype=np.int64)
        k = 0
        for i in range(pts.shape[0]):
            u = pts[i]
            if best[u] < -outside_tol:
                lost[k] = u
                k += 1
    return worst, lost


@njit(cache=True)
def _worst_per_cell(pts, ratio, excess, X, Y, x0, y0, H, nx, ny, slack):
    """Worst point breaking the bound per cell of an nx x ny grid of size H (-1: none)."""
    worst = np.full(nx * ny, -1, dtype=np.int64)
    for i in range(pts.shape[0]):
        u = pts[i]
        if excess[u] > slack:
            cx = min(nx - 1, max(0, int((X[u] - x0) / H)))
            cy = min(ny - 1, max(0, int((Y[u] - y0) / H)))
            c = cy * nx + cx
            if worst[c] < 0 or ratio[u] > ratio[worst[c]]:
                worst[c] = u
    return worst


@njit(cache=True)
def _check_edges(E2, is_orig, force, X, Y, Z, Eps, P, F0, N0, vt_ptr, vt_idx, slack, maxsteps, kept,
                 ratio, use_floor, floor, ins_out, seg_out, acc, passed):
    """Walk every new edge of the result through the original triangulation.

    Broken bound at a crossing with original edge (a, b): insert the worse of a, b not yet
    kept, or make (a, b) a constraint when both are kept. Over-long new edges (density floor)
    get the crossed original edge nearest their midpoint the same way. Returns (number of
    insertions, number of new segments) written to ins_out / seg_out
    acc[0] = max excess over
    the edges that passed, acc[1] = max |dz|.
    """
    out = np.empty(3)
    hit = np.empty(4, dtype=np.int64)
    ni = 0
    ns = 0
    for e in range(E2.shape[0]):
        if is_orig[e]:
            continue
        p = E2[e, 0]
        q = E2[e, 1]
        out[0] = -np.inf
        out[1] = 0.0
        out[2] = 0.0
        ok = walk(p, q, X, Y, Z, Eps, P, F0, N0, vt_ptr, vt_idx, slack, maxsteps, out, hit)
        a = -1
        b = -1
        passed[e] = ok
        if ok:
            if out[0] > acc[0]:
                acc[0] = out[0]
            if out[2] > acc[1]:
                acc[1] = out[2]
            if force[e] and hit[2] >= 0:  # an edge of a new sliver
                a = hit[2]
                b = hit[3]
            elif use_floor:
                L = math.sqrt((X[p] - X[q]) ** 2 + (Y[p] - Y[q]) ** 2)
                if L > max(floor[p], floor[q]) and hit[2] >= 0:
                    a = hit[2]
                    b = hit[3]
            passed[e] = a < 0
        elif hit[0] >= 0 and hit[1] < 0:  # an original vertex on the edge is off
            ins_out[ni] = hit[0]
            ni += 1
            continue
        elif hit[0] >= 0:
            a = hit[0]
            b = hit[1]
        elif hit[2] >= 0:  # walk failure: refine where it was
            a = hit[2]
            b = hit[3]
        else:  # nothing crossed and no way through: the input is not one planar surface
            return ni, -1 - e
        if a < 0:
            continue
        if kept[a] and kept[b]:
            seg_out[ns, 0] = a
            seg_out[ns, 1] = b
            ns += 1
        elif kept[a]:
            ins_out[ni] = b
            ni += 1
        elif kept[b]:
            ins_out[ni] = a
            ni += 1
        else:
            ins_out[ni] = a if ratio[a] >= ratio[b] else b
            ni += 1
    return ni, ns


@njit(cache=True)
def _is_orig_edge(p, q, vt_ptr, vt_idx, F0):
    for s in range(vt_ptr[p], vt_ptr[p + 1]):
        t = vt_idx[s]
        if F0[t, 0] == q or F0[t, 1] == q or F0[t, 2] == q:
            return True
    return False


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
            isor = _is_orig_edge(a, b, vt_ptr, vt_idx, F0)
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
def _canonical_edges(F, nbr):
    """Each undirected edge once: (a, b), its triangle and slot."""
    m = F.shape[0]
    cnt = 0
    for t in range(m):
        for e in range(3):
            if nbr[t, e] < 0 or F[t, e] < F[t, (e + 1) % 3]:
                cnt += 1
    E2 = np.empty((cnt, 2), dtype=np.int64)
    where = np.empty((cnt, 2), dtype=np.int64)
    k = 0
    for t in range(m):
        for e in range(3):
            if nbr[t, e] < 0 or F[t, e] < F[t, (e + 1) % 3]:
                E2[k, 0] = F[t, e]
                E2[k, 1] = F[t, (e + 1) % 3]
                where[k, 0] = t
                where[k, 1] = e
                k += 1
    return E2, where


@njit(cache=True)
def _canonical_orig_edges(F0, N0):
    """Original edges, each once."""
    E2, _ = _canonical_edges(F0, N0)
    return E2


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


@njit(cache=True)
def _slivers(F, X, Y, sin_min, is_orig_tri):
    """Mask of new triangles whose smallest angle is below the sliver angle."""
    out = np.zeros(F.shape[0], dtype=np.bool_)
    for t in range(F.shape[0]):
        if is_orig_tri[t]:
            continue
        a = F[t, 0]
        b = F[t, 1]
        c = F[t, 2]
        d2 = (X[b] - X[a]) * (Y[c] - Y[a]) - (Y[b] - Y[a]) * (X[c] - X[a])
        lab = math.sqrt((X[b] - X[a]) ** 2 + (Y[b] - Y[a]) ** 2)
        lbc = math.sqrt((X[c] - X[b]) ** 2 + (Y[c] - Y[b]) ** 2)
        lca = math.sqrt((X[a] - X[c]) ** 2 + (Y[a] - Y[c]) ** 2)
        smallest = min(lab, min(lbc, lca))
        if d2 < sin_min * (lab * lbc * lca / smallest):
            out[t] = True
    return out


@njit(cache=True)
def _worst_in_triangles(mask, pts, tri_of, best, ratio, ntri):
    """Worst point (largest ratio) of each masked triangle, -1 where it holds none."""
    worst = np.full(ntri, -1, dtype=np.int64)
    wr = np.full(ntri, -1.0)
    for i in range(pts.shape[0]):
        u = pts[i]
        t = tri_of[u]
        if t >= 0 and mask[t] and best[u] >= -1e-12 and ratio[u] > wr[t]:
            wr[t] = ratio[u]
            worst[t] = u
    return worst


# --------------------------------------------------------------------------------------------
# the refinement
# --------------------------------------------------------------------------------------------


def _in_sorted(keys: NDArray[np.int64], table: NDArray[np.int64]) -> NDArray[np.bool_]:
    if len(table) == 0:
        return np.zeros(len(keys), bool)
    pos = np.minimum(np.searchsorted(table, keys), len(table) - 1)
    return table[pos] == keys


class _Refiner:
    """The state of one refinement: kept vertices, constraint segments, the last CDT."""

    def __init__(self, tin: OriginalTIN, tol: Tolerance) -> None:
        self.tin = tin
        n = tin.n
        f = tin.faces
        self.kept = tin.referenced & ~tin.removable
        # constraints: the original edges between frozen vertices (borders, boundary of R, LR
        # pieces outside the outer border). Not those between inserted vertices: forcing them
        # would cost the Delaunay choice its freedom (and Triangle its speed) for nothing.
        orig_edges = _canonical_orig_edges(f, tin.N0)
        self.frozen_segs = orig_edges[self.kept[orig_edges[:, 0]] & self.kept[orig_edges[:, 1]]]
        # original boundary half-edges (a, b), mesh on the left: (b, a) seeds the hole fill
        bd = tin.N0 < 0
        self.bnd_half = np.stack([f[bd], np.roll(f, -1, axis=1)[bd]], axis=1)
        self.extra_seg = np.zeros((0, 2), dtype=np.int64)
        self.extra_keys = np.zeros(0, dtype=np.int64)
        self.verified = np.zeros(0, dtype=np.int64)  # new edges that passed the walk
        self.edge_acc = np.array([-np.inf, 0.0])  # max excess, max |dz| over walked edges
        self.pts_all = np.flatnonzero(tin.referenced)
        self.sin_min = math.sin(math.radians(tol.sliver_angle_deg))
        # bucket grid over the referenced vertices, ~2 per cell
        X, Y = tin.X, tin.Y
        self.x0, self.y0 = float(X[self.pts_all].min()), float(Y[self.pts_all].min())
        w = float(X[self.pts_all].max()) - self.x0
        hgt = float(Y[self.pts_all].max()) - self.y0
        area = max(w * hgt, 1e-300)
        self.h = max(math.sqrt(2.0 * area / max(1, len(self.pts_all))), 1e-12 * tin.scale, 1e-300)
        self.nx = max(1, int(w / self.h) + 1)
        self.ny = max(1, int(hgt / self.h) + 1)
        self.passes = 0
        self.orig_area2 = float(_area2(tin.X, tin.Y, f).sum())
        self.ratio = np.zeros(n)
        self.excess = np.full(n, -np.inf)
        self.best = np.full(n, -np.inf)
        self.tri_of = np.full(n, -1, dtype=np.int64)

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
        _, seg_edge = _half_edge_info(F, nbr, tin.vt.ptr, tin.vt.idx, tin.faces, self.extra_keys, n)
        hole = _flood_holes(nbr, seeds, seg_edge)
        F, nbr = _drop_triangles(F, nbr, hole)
        a2 = float(_area2(tin.X, tin.Y, F).sum())
        if abs(a2 - self.orig_area2) > 1e-9 * abs(self.orig_area2):
            raise MeshError(
                f"refinement: the CDT of the kept vertices covers plan area {a2 / 2:.6g} instead of "
                f"{self.orig_area2 / 2:.6g}",
                hint="the boundary of the surface must be closed loops of edges between frozen vertices",
            )
        return F, nbr

    def measure(self, F: NDArray[np.int64]) -> NDArray[np.int64]:
        """Locate and measure every vertex not kept; returns those points."""
        tin = self.tin
        pts = self.pts_all[~self.kept[self.pts_all]]
        cnt, order = _bucket_grid(tin.X, tin.Y, pts, self.x0, self.y0, self.h, self.nx, self.ny)
        self.best[pts] = -np.inf
        self.tri_of[pts] = -1
        _locate_and_measure(F, tin.X, tin.Y, tin.Z, tin.eps, cnt, order, self.x0, self.y0, self.h,
                            self.nx, self.ny, tin.slack, self.tri_of, self.best, self.ratio, self.excess)
        return pts

    def fixes(self, F: NDArray[np.int64], nbr: NDArray[np.int64],
              pts: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Vertices to insert and segments to add so that the next pass is closer to the bound."""
        tin = self.tin
        n = tin.n
        worst, lost = _worst_per_triangle(pts, self.tri_of, self.best, self.ratio, self.excess, tin.slack,
                                          len(F), 1e-12)
        # plus the worst point per cell of a grid with about as many cells as kept vertices:
        # the kept set can double per pass while triangles are still large (geometric growth,
        # ~log2(output / frozen) passes instead of one pass per ring of new triangles)
        H = math.sqrt(abs(self.orig_area2) / 2.0 / max(1, int(self.kept.sum())))
        cw = _worst_per_cell(pts, self.ratio, self.excess, tin.X, tin.Y, self.x0, self.y0, H,
                             int(self.nx * self.h / H) + 1, int(self.ny * self.h / H) + 1, tin.slack)
        ins = np.concatenate([worst[worst >= 0], cw[cw >= 0], lost])
        orig_he, _ = _half_edge_info(F, nbr, tin.vt.ptr, tin.vt.idx, tin.faces, self.extra_keys, n)
        sl = _slivers(F, tin.X, tin.Y, self.sin_min, orig_he.all(axis=1))
        empty = np.zeros(len(F), bool)
        if sl.any():
            w = _worst_in_triangles(sl, pts, self.tri_of, self.best, self.ratio, len(F))
            ins = np.concatenate([ins, w[w >= 0]])
            empty = sl & (w < 0)  # a new sliver holding no vertex: its edges get refined
        if len(ins) > 0.05 * int(self.kept.sum()):
            return np.unique(ins), np.zeros((0, 2), np.int64)
        # (nearly) every vertex within eps: walk the new edges through the original surface too,
        # so that the tail of few insertions does not cost one rebuild per kind of fix
        E2, where = _canonical_edges(F, nbr)
        is_orig = orig_he[where[:, 0], where[:, 1]]
        keys = np.minimum(E2[:, 0], E2[:, 1]) * n + np.maximum(E2[:, 0], E2[:, 1])
        # an edge that passed in an earlier pass passes again (same eps): walk only new ones
        is_orig = is_orig | _in_sorted(keys, self.verified)
        o = nbr[where[:, 0], where[:, 1]]
        force = empty[where[:, 0]] | ((o >= 0) & empty[np.maximum(o, 0)])
        ins_out = np.empty(len(E2), dtype=np.int64)
        seg_out = np.empty((len(E2), 2), dtype=np.int64)
        passed = np.zeros(len(E2), bool)
        ni, ns = _check_edges(E2, is_orig, force, tin.X, tin.Y, tin.Z, tin.eps, tin.P, tin.faces, tin.N0,
                              tin.vt.ptr, tin.vt.idx, tin.slack, tin.maxsteps, self.kept, self.ratio,
                              tin.use_floor, tin.floor, ins_out, seg_out, self.edge_acc, passed)
        if ns < 0:
            e = -1 - ns
            raise MeshError(
                f"refinement: edge ({int(E2[e, 0])}, {int(E2[e, 1])}) of the refined surface cannot be traced "
                "through the original one",
                hint="the surface must be one planar triangulation of its domain (method='removal' may cope)",
            )
        segs = np.sort(seg_out[:ns], axis=1)
        self.verified = np.unique(np.concatenate([self.verified, keys[passed & ~is_orig]]))
        return np.unique(np.concatenate([ins, ins_out[:ni]])), segs

    def run(self, progress: Callable[[float], None] | None = None) -> NDArray[np.int64]:
        """Passes until nothing is off; returns the refined triangles."""
        n_ref = max(1, len(self.pts_all))
        while True:
            self.passes += 1
            F, nbr = self.triangulate()
            pts = self.measure(F)
            ins, segs = self.fixes(F, nbr, pts)
            if progress is not None:
                progress(float(np.count_nonzero(self.excess[pts] <= self.tin.slack)) / n_ref)
            if len(ins) == 0 and len(segs) == 0:
                self.F, self.pts = F, pts
                return F
            if len(ins) and self.kept[ins].any():
                raise MeshError("refinement: a kept vertex was asked for again (internal error)")
            if len(segs):
                keys = segs[:, 0] * self.tin.n + segs[:, 1]
                fresh = ~_in_sorted(keys, self.extra_keys)
                if not fresh.any() and len(ins) == 0:
                    raise MeshError("refinement made no progress (internal error)",
                                    hint="report the input; method='removal' simplifies it meanwhile")
                self.extra_seg = np.concatenate([self.extra_seg, segs[fresh]])
                self.extra_keys = np.unique(np.concatenate([self.extra_keys, keys[fresh]]))
            self.kept[ins] = True


def _area2(X, Y, F):
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    return (X[b] - X[a]) * (Y[c] - Y[a]) - (Y[b] - Y[a]) * (X[c] - X[a])


def _ccw(F, X, Y):
    s = _area2(X, Y, F)
    return np.where((s < 0)[:, None], F[:, ::-1], F)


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
    """Greedy refinement with the exact vertical bound (then a removal pass); see the module.

    Same parameters and result as :func:`collar.simplify.simplify`
    ``removal_pass=False``
    returns the refined surface alone. ``stats`` adds ``passes``, ``refined_vertices``,
    ``seconds_refine`` and ``seconds_removal``.
    """
    t0 = time.perf_counter()
    tin = OriginalTIN(vertices, faces, eps, frozen, density_floor)
    if tin.m == 0:
        return SimplifyResult(np.zeros(tin.n, bool), tin.faces.copy(), 0, {"max_excess": 0.0, "method": "refine"})
    r = _Refiner(tin, tol)
    report = progress or (lambda f: None)
    F = r.run(lambda f: report(0.7 * f))
    t1 = time.perf_counter()
    pts = r.pts
    max_ex = max(float(r.excess[pts].max()) if len(pts) else -np.inf, float(r.edge_acc[0]))
    max_dz = max(float((r.excess[pts] + tin.eps[pts]).max()) if len(pts) else 0.0, float(r.edge_acc[1]))
    refined = int(r.kept.sum())
    keep = r.kept.copy()
    if removal_pass:
        point_tri = np.full(tin.n, -1, dtype=np.int64)
        point_tri[pts] = r.tri_of[pts]
        state = RemovalState.from_surface(tin, F, keep, point_tri)
        res = remove_vertices(tin, state, progress=lambda f: report(0.7 + 0.3 * f), tol=tol)
        keep, F = res.keep, res.faces
        max_ex = max(max_ex, res.stats["max_excess"])
        max_dz = max(max_dz, res.stats["max_abs_dz"])
    report(1.0)
    stats = {
        "method": "refine",
        "max_excess": max_ex,
        "max_abs_dz": max_dz,
        "slack": tin.slack,
        "passes": r.passes,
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
    """The simplification curve in one refinement: faces and vertices at each eps level.

    ``eps = eps_unit * level``. Levels are taken from the largest down
    the refinement of a
    level goes on from the previous one's vertices and constraints (a surface within a larger
    eps is a valid start for a smaller one), so the whole sweep costs about one refinement at
    its smallest level. The sweep stops after the first level whose output exceeds
    ``max_fraction`` of the input vertices (the knee lies well above
    issue 14 allows raising
    the smallest eps to where the output is 50 % of the input). Counts are those of the refined
    surface, before the removal pass of :func:`refine`: an upper bound of its output, measured
    in bench/results.md.

    Returns (levels done, increasing
    n_faces
    n_vertices).
    """
    lv = np.sort(np.asarray(levels, dtype=np.float64))[::-1]
    unit = np.asarray(eps_unit, dtype=np.float64)
    tin = OriginalTIN(vertices, faces, unit * (lv[0] if len(lv) else 0.0), frozen)
    done_e: list[float] = []
    nf: list[int] = []
    nv: list[int] = []
    if tin.m == 0:
        return np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64)
    r = _Refiner(tin, tol)
    n_ref = int(tin.referenced.sum())
    for e in lv.tolist():
        if e == 0.0:  # eps 0: the unsimplified surface (exactly coplanar vertices not counted)
            done_e.append(e)
            nf.append(tin.m)
            nv.append(n_ref)
            break
        tin.set_eps(unit * e)
        r.verified = np.zeros(0, dtype=np.int64)  # an edge within a larger eps may not be within this one
        F = r.run()
        done_e.append(e)
        nf.append(len(F))
        nv.append(int(r.kept.sum()))
        if nv[-1] > max_fraction * n_ref:
            break
    return np.array(done_e[::-1]), np.array(nf[::-1], np.int64), np.array(nv[::-1], np.int64)
